"""Batched evaluation plays every episode exactly as running it alone would (per-episode noise),
and a run's kept vector env (`EvalEnvs`) gives the same outcome as a fresh one."""

import dataclasses

import torch

from mbabench.bench.policy import _fit_arrays
from mbabench.evaluate import EvalEnvs, evaluate
from mbabench.policies import build_policy
from mbabench.profiles import resolve_profile
from mbabench.tasks import get_task

SPEC = get_task("metaworld/drawer-open")


def _policy():
    torch.manual_seed(0)
    p = build_policy("dp3_mba", 4, 9, resolve_profile("smoke"))
    p.fit_normalizer(_fit_arrays(SPEC) | {"agent_pos": _fit_arrays(SPEC)["agent_pos"][:, :9]})
    return p.eval()


def test_batched_equals_one_by_one(toy_env):
    policy = _policy()
    cfg = dataclasses.replace(resolve_profile("smoke").eval, episodes=3, max_steps=16)
    batched = evaluate(policy, SPEC, cfg)
    alone = [evaluate(policy, SPEC, dataclasses.replace(cfg, seed_base=cfg.seed_base + k), episodes=1).episodes[0] for k in range(3)]
    for a, b in zip(batched.episodes, alone):
        assert a["seed"] == b["seed"] and a["steps"] == b["steps"]
        assert abs(a["return"] - b["return"]) < 1e-4 and a["success"] == b["success"]


def test_kept_envs_give_the_same_outcome(toy_env):
    policy = _policy()
    cfg = dataclasses.replace(resolve_profile("smoke").eval, episodes=2, max_steps=16)
    fresh = evaluate(policy, SPEC, cfg)
    with EvalEnvs(SPEC, cfg) as envs:
        first, second = evaluate(policy, SPEC, cfg, envs=envs), evaluate(policy, SPEC, cfg, envs=envs)
        assert envs._env is not None  # kept open between evaluations
    assert envs._env is None
    assert [r["return"] for r in first.episodes] == [r["return"] for r in second.episodes] == [r["return"] for r in fresh.episodes]
