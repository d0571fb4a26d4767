"""scripts/gpu-check.sh --tiny runs the whole GPU check on CPU (smoke profile) and prints every section."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_gpu_check_tiny_runs_on_cpu(tmp_path):
    env = {**os.environ, "PY": sys.executable, "PYTHONPATH": str(ROOT)}
    out = tmp_path / "gpu.json"
    proc = subprocess.run(["bash", str(ROOT / "scripts" / "gpu-check.sh"), "--tiny", "--json", str(out)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for needle in ("fp32 (fast path", "dp_mba/dp inference", "evaluation: 2 episodes", "gpu-check: done"):
        assert needle in proc.stdout, needle
    res = json.loads(out.read_text())
    rows = res["variants"]["fp32"]["rows"]
    assert [r["policy"] for r in rows] == ["dp", "dp_mba", "dp3", "dp3_mba"]
    assert all(r["train_step_ms_fast"] > 0 and r["parameters"] == r["parameters_plain"] for r in rows)
