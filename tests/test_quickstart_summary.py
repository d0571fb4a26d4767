"""The quickstart's last screen gives the curves measured before as ranges, each with its CPU."""

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "quickstart_summary.py"


def _summary():
    spec = importlib.util.spec_from_file_location("quickstart_summary", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_expected_curves_are_ranges_over_the_cpus_they_were_measured_on():
    q = _summary()
    dp3, mba = q.expected_lines("metaworld/drawer-open")
    assert dp3.startswith("  dp3: 0 / 60 / 50–60 %") and "Intel Xeon (AMX) 0/60/50" in dp3 and "Zen 5" in dp3
    assert mba.startswith("  dp3_mba: 0 / 60–70 / 70–80 %")
    assert q.expected_lines("metaworld/hammer") == []  # no claim for a task nobody measured
