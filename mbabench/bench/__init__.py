"""Speed and memory benchmarks (`mbabench bench ...`); each compares against a baseline in the same process."""
