"""The Ray executor on the smoke profile with the real trainer, on a local 2-CPU Ray instance."""

import os
import shutil
import tempfile

import pytest
from rich.console import Console
from synthetic_demos import write_store_like

from mbabench.results import RunResult, read_table
from mbabench.sweep import state as S
from mbabench.sweep.plan import make_plan

ray = pytest.importorskip("ray")
QUIET = Console(file=open(os.devnull, "w"))


@pytest.fixture
def local_ray(monkeypatch):
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    temp = tempfile.mkdtemp(prefix="mbr", dir="/tmp")  # short: Ray's socket paths must fit in 107 bytes
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=temp)
    yield
    ray.shutdown()
    shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_ray_runs_the_smoke_plan_into_the_same_layout(tmp_path, local_ray):
    from mbabench.sweep.ray_executor import run_ray

    data = tmp_path / "data"
    write_store_like(data, "metaworld/reach")
    # The smoke profile, shortened further (1 epoch, 1 evaluation episode of 8 steps) to keep the test fast.
    overrides = {"training.num_epochs": "1", "eval.episodes": "1", "eval.max_steps": "8"}
    plan = make_plan(tasks="metaworld/reach", policies="dp3_mba", seeds="0", profile="smoke",
                     out=tmp_path / "results", overrides=overrides)
    outcome = run_ray(plan, demos=data, retries=0, device="cpu", overrides=overrides, console=QUIET)
    assert outcome.ok and sorted(outcome.ran, key=str) == sorted(plan.runs, key=str)
    for key in plan.runs:
        folder = plan.folder(key)
        assert RunResult.read(folder).policy == key.policy
        assert len(read_table(folder, "evals.parquet")) >= 1
        st = S.read_state(folder)
        assert (st.status, st.attempts) == ("done", 1)
    again = run_ray(plan, demos=data, retries=0, device="cpu", overrides=overrides, console=QUIET)
    assert again.ran == [] and again.done == list(plan.runs)  # nothing is rerun


def test_missing_ray_is_a_one_line_install_hint(monkeypatch):
    import builtins

    from mbabench.errors import MbabenchError
    from mbabench.sweep import ray_executor

    real_import = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(MbabenchError, match=r"pip install 'mbabench\[ray\]'"):
        ray_executor._import_ray()
