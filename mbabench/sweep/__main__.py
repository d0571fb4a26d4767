"""`python -m mbabench.sweep '<json job>'`: run one sweep job in this process (see mbabench.sweep.worker)."""

import sys

from mbabench.memory import limit_malloc_arenas

limit_malloc_arenas()  # before any thread starts (mbabench.memory)

from mbabench.sweep.worker import main  # noqa: E402

sys.exit(main())
