"""The example plug-in (examples/mbabench-flow) end to end at the smoke profile: train, eval, the report
pairing it with its variant and with DP3 (`--pairs`), and a sweep that runs its +MBA variant.

Skipped unless the example is installed (`pip install -e examples/mbabench-flow`; the Makefile's setup does).
"""

from __future__ import annotations

import importlib.util
import os

import pytest
from rich.console import Console

pytestmark = pytest.mark.skipif(importlib.util.find_spec("mbabench_flow") is None,
                                reason="the example plug-in is not installed: pip install -e examples/mbabench-flow")

TASK = "metaworld/reach"
FAST = {"training.num_epochs": "2", "training.max_steps_per_epoch": "4", "eval.episodes": "1", "eval.max_steps": "8",
        "flow.num_steps": "2"}


@pytest.fixture
def installed(monkeypatch):
    """The registry as installed (other tests swap in fake entry points), and no reference from them."""
    from mbabench.policies import reset_registry
    from mbabench.policies.registry import REFERENCES_ENV

    monkeypatch.setenv(REFERENCES_ENV, "")
    reset_registry()
    yield
    reset_registry()


def test_flow_heads_sample_by_euler_steps_and_mba_wraps_them(installed):
    import torch
    from mbabench_flow import FlowHead

    from mbabench.policies import build_policy
    from mbabench.profiles import resolve_profile

    smoke = resolve_profile("smoke", {"flow.num_steps": "4"})
    flow, flow_mba = (build_policy(p, 4, 9, smoke) for p in ("flow", "flow_mba"))
    assert isinstance(flow.action_head, FlowHead) and isinstance(flow_mba.object_head, FlowHead)
    assert flow_mba.host.action_head.cond_dim == flow.obs_feature_dim + smoke.mba.motion_embed_dim
    calls = []
    flow.action_head.model.register_forward_hook(lambda *_: calls.append(1))
    flow.predict_action({"point_cloud": torch.randn(2, 2, 32, 3), "agent_pos": torch.randn(2, 2, 9)})
    assert len(calls) == 4  # one UNet call per Euler step


def test_flow_and_flow_mba_train_evaluate_and_report_as_a_pair(installed, tmp_path):
    from typer.testing import CliRunner

    from mbabench import report
    from mbabench.cli import app
    from mbabench.demos.synthetic import write_synthetic_store
    from mbabench.evaluate import evaluate_run
    from mbabench.io import read_json
    from mbabench.train import train_run

    demos, out = tmp_path / "data", tmp_path / "results"
    write_synthetic_store(demos, TASK, episodes=3, length=24)
    for policy in ("flow", "flow_mba", "dp3"):
        train_run(TASK, policy, 0, "smoke", out=out, demos=demos, overrides=FAST, progress=False)
    folder = out / "metaworld" / "reach" / "flow" / "smoke" / "seed0"
    config = read_json(folder / "config.json")
    assert config["plugin"]["package"] == "mbabench-flow" and config["profile"]["flow"]["num_steps"] == 2
    assert evaluate_run(folder, episodes=1, device="cpu").success_rate in (0.0, 1.0)

    rep = report.build(out, fmt="markdown", compare_paper=False)  # every base with its +MBA variant
    assert {(r.base, r.mba) for r in rep.paired.itertuples()} == {("flow", "flow_mba")}
    res = CliRunner().invoke(app, ["report", "--results", str(out), "--format", "markdown", "--pairs", "dp3:flow,flow:flow_mba",
                                   "--out", str(tmp_path / "pairs")], env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    stats = (tmp_path / "pairs" / "stats.md").read_text()
    assert "DP3 → flow" in stats and "flow → flow+MBA" in stats and "Pairs given with --pairs" in stats
    assert (tmp_path / "pairs" / "forest.png").exists()
    res = CliRunner().invoke(app, ["report", "--results", str(out), "--pairs", "dp3:flw"])
    assert res.exit_code != 0 and "no finished runs of flw" in str(res.exception)


def test_a_sweep_runs_the_plugins_mba_variant_in_its_worker_process(installed, tmp_path):
    """The worker finds the plug-in through its entry point, as it finds a built-in."""
    from mbabench.demos.synthetic import write_synthetic_store
    from mbabench.io import read_json
    from mbabench.sweep import run_sweep
    from mbabench.sweep.plan import make_plan

    demos, out = tmp_path / "data", tmp_path / "results"
    write_synthetic_store(demos, TASK, episodes=3, length=24)
    one_epoch = {**FAST, "training.num_epochs": "1"}  # one evaluation: the worker's start is most of the time
    plan = make_plan(tasks=TASK, policies="flow_mba", seeds="0", profile="smoke", out=out, overrides=one_epoch)
    outcome = run_sweep(plan, demos=demos, generate=False, workers=1, retries=0, device="cpu", overrides=one_epoch,
                        console=Console(file=open(os.devnull, "w")))
    assert outcome.ok
    config = read_json(out / "metaworld" / "reach" / "flow_mba" / "smoke" / "seed0" / "config.json")
    assert config["plugin"]["reference"] == "mbabench_flow:POLICY" and config["profile"]["flow"]["num_steps"] == 2
