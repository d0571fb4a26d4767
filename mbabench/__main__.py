from mbabench.cli import main

main()
