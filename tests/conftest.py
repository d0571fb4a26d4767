"""Test-wide settings: headless rendering, one torch thread (the CI machine has 2 cores).

One thread in the test processes that tests start too (`OMP_NUM_THREADS`): with torch's default of a
thread per core, a subprocess beside any other busy process crawls (a VRL3 smoke `train-expert` took 136 s
instead of 7 s with one of the two cores taken, docs/platform.md#torch-threads-beside-other-work)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_AUTH_MODE", "disabled")
# rich fixes a console's width when it is made, and the CLI makes its console on import: without one width
# for the whole session, whichever test imported the CLI first would set it for every later test (and
# the tests that read tables would pass or fail with the order, or with the pytest-xdist worker they ran in)
os.environ.setdefault("COLUMNS", "250")
_icd = os.path.expanduser("~/.cache/mbabench-vulkan/lvp_icd_local.json")
if "VK_ICD_FILENAMES" not in os.environ and os.path.exists(_icd):
    os.environ["VK_ICD_FILENAMES"] = _icd

import torch  # noqa: E402

torch.set_num_threads(1)

from toys import _one_thread, toy_demos, toy_env  # noqa: E402,F401  (fixtures for every test)
