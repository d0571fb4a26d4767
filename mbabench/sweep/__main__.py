"""`python -m mbabench.sweep '<json job>'`: run one sweep job in this process (see mbabench.sweep.worker)."""

import sys

from mbabench.sweep.worker import main

sys.exit(main())
