"""`mbabench eval-expert`: score any demo expert on demo generation's attempts, one Parquet row per episode.

Every expert kind goes through the same loop (MetaWorld scripted, DexArt scripted, PPO, VRL3, the
Adroit scripted experts). Episode k resets with `demos.generate.episode_seed(seed, task, k)`, the
seed demo generation gives its k-th attempt, so an expert always gets the same score and the score
describes exactly the attempts `generate-demos --seed S` will make. An episode runs the task's full
`episode_length` (the demo length) and is scored by the task's success rule under the `mbabench`
protocol (`evaluate.SCORING`: MetaWorld any step, Adroit and DexArt the flag at the episode's end);
`passes_filter` says whether the suite's demo filter (`keep_demo`) would keep it, and `success_dp3`
is the same episode under DP3's rule (`tasks.yaml` `success_dp3`: on Adroit the mean of the last two
flags, so an episode whose flag flips on its last step scores 0.5). The env is the one demo
generation builds (`demos.generate.demo_env_kwargs`: DexArt's with DP3's fork's thresholds).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from mbabench.errors import MbabenchError
from mbabench.overrides import COUNT
from mbabench.tasks import TaskSpec

EPISODE_COLUMNS = {"task": "string", "expert": "string", "episode": "int64", "seed": "int64", "success": "float64",
                   "success_dp3": "float64", "success_any_step": "bool", "first_success_step": "int64", "return": "float64", "steps": "int64",
                   "passes_filter": "bool", "wall_s": "float64"}


@dataclasses.dataclass
class ExpertEval:
    """One expert's episodes (rows of EPISODE_COLUMNS) and their summary."""

    task: str
    expert: str
    episodes: list[dict]

    def mean(self, column: str, successful_only: bool = False) -> float:
        """Mean of a per-episode column (`successful_only`: over episodes that succeeded at some step)."""
        values = [e[column] for e in self.episodes if e["success_any_step"] or not successful_only]
        return float(np.mean(values)) if values else float("nan")

    @property
    def success_rate(self) -> float:
        return self.mean("success")


def evaluate_expert(spec: TaskSpec, expert: str | Path | None = None, episodes: int = 30, seed: int = 0,
                    out: Path | str | None = None, progress=None) -> ExpertEval:
    """Roll `episodes` deterministic episodes of an expert (a kind name, a checkpoint path, or None for the
    task's default); writes the per-episode rows to `out` (Parquet) when given."""
    from mbabench.demos.generate import episode_seed
    from mbabench.evaluate import SCORING, success_rule
    from mbabench.experts import resolve_expert
    from mbabench.suites import make_env, suite_module

    if episodes <= 0:
        raise MbabenchError(f"--episodes must be positive, got {episodes}")
    COUNT.check("--episodes", episodes)  # at most an int32's worth, as every count
    episode_seed(seed, spec.id, 0)  # a bad --seed fails before the expert and the env are built
    kind, agent = resolve_expert(spec, expert)
    suite = suite_module(spec)
    score = SCORING[(success_rule(spec, "mbabench"), "mbabench")]
    score_dp3 = SCORING[(success_rule(spec, "dp3"), "dp3")]
    from mbabench.demos.generate import demo_env_kwargs

    env = make_env(spec, render=getattr(agent, "needs_render", True), **demo_env_kwargs(suite))  # generate-demos' env
    rows = []
    try:
        for k in range(episodes):
            s = episode_seed(seed, spec.id, k)
            t0 = time.perf_counter()
            obs, _ = env.reset(seed=s)
            agent.reset()
            infos, ret = [], 0.0
            for _ in range(spec.episode_length):
                obs, r, terminated, truncated, info = env.step(np.asarray(agent.act(obs), dtype=np.float32))
                infos.append(info)
                ret += float(r)
                if terminated or truncated:
                    break
            flags = [bool(i.get("success", False)) for i in infos]
            rows.append({"task": spec.id, "expert": kind, "episode": k, "seed": s,
                         "success": float(score(any(flags), flags[-2:])),
                         "success_dp3": float(score_dp3(any(flags), flags[-2:])), "success_any_step": any(flags),
                         "first_success_step": flags.index(True) if any(flags) else -1, "return": ret,
                         "steps": len(infos), "passes_filter": bool(suite.keep_demo(infos)),
                         "wall_s": time.perf_counter() - t0})
            if progress:
                progress(k + 1, episodes)
    finally:
        env.close()
    if out is not None:
        write_episodes(rows, Path(out))
    return ExpertEval(spec.id, kind, rows)


def write_episodes(rows: list[dict], path: Path) -> None:
    import pandas as pd

    from mbabench.io import write_parquet

    df = pd.DataFrame(rows, columns=list(EPISODE_COLUMNS)).astype(EPISODE_COLUMNS)
    write_parquet(df, path)
