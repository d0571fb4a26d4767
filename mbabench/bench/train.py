"""`mbabench bench train`: whole short training runs (N steps + one evaluation) timed end to end,
on the plain path (fp32 eager reference) and the fast path (the profile's precision and hot path),
alternating in one process so machine load hits both alike.

A run here is exactly `mbabench train` with `--set training.num_epochs=1
training.max_steps_per_epoch=N eval.rollout_every=1 eval.episodes=E` into a temporary folder, so
it includes what a real run pays once: building the policy, loading the demos, fitting the
normalizer, building the evaluation envs.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import read_json

PATH_OVERRIDES = {"plain": {"training.precision": "fp32", "training.fast_path": "false", "training.compile": "false"}, "fast": {}}


def bench_train(task: str = "metaworld/drawer-open", policies: tuple[str, ...] = ("dp3", "dp3_mba", "dp", "dp_mba"),
                profile: str = "cpu", steps: int = 10, episodes: int = 2, demos: Path = Path("data"), device: str = "auto",
                overrides: dict | None = None, paths: tuple[str, ...] = ("plain", "fast")) -> dict:
    """Per policy and path: wall time of the whole run, its training and evaluation parts, s/step, and
    the process's peak resident memory during the run (`peak_rss_mb_<path>`)."""
    from mbabench import results
    from mbabench.memory import peak_rss_bytes, release_freed_memory, reset_peak_rss
    from mbabench.train import train_run

    if steps < 1 or episodes < 1:
        raise MbabenchError("--steps and --episodes must be >= 1")
    unknown = [p for p in paths if p not in PATH_OVERRIDES]
    if unknown:
        raise MbabenchError(f"unknown path(s) {', '.join(unknown)}; choose from {', '.join(PATH_OVERRIDES)}")
    base = {"training.num_epochs": "1", "training.max_steps_per_epoch": str(steps), "eval.rollout_every": "1",
            "eval.episodes": str(episodes), **(overrides or {})}
    rows = []
    with tempfile.TemporaryDirectory(prefix="mbabench-bench-train-") as tmp:
        for pid in policies:
            row: dict = {"policy": pid, "steps": steps, "episodes": episodes}
            for path in paths:
                release_freed_memory()  # what the previous run left freed is not counted against this one
                reset_peak_rss()
                t0 = time.perf_counter()
                folder = train_run(task, pid, 0, profile, out=Path(tmp) / path, demos=demos, overrides={**base, **PATH_OVERRIDES[path]},
                                   resume=False, device=device, progress=False)
                wall = time.perf_counter() - t0
                peak_mb = peak_rss_bytes() / 2**20
                log, evals = results.read_table(folder, C.RUN_TRAIN_LOG), results.read_table(folder, C.RUN_EVALS)
                train_s, eval_s = float(log["epoch_time_s"].sum()), float(evals["eval_time_s"].sum())
                trained = int(log["step"].iloc[-1])  # optimizer steps the run took (fewer if the demos are short)
                used = read_json(folder / C.RUN_CONFIG)["profile"]["training"]  # what the run was trained with
                row |= {f"wall_s_{path}": wall, f"train_s_{path}": train_s, f"eval_s_{path}": eval_s,
                        f"steps_{path}": trained, f"s_per_step_{path}": train_s / max(trained, 1),
                        f"precision_{path}": used["precision"], f"fast_path_{path}": used["fast_path"],
                        f"success_{path}": float(evals["success_rate"].iloc[-1]), f"peak_rss_mb_{path}": peak_mb}
            if {"plain", "fast"} <= set(paths):
                row |= {f"{k}_speedup": row[f"{k}_plain"] / row[f"{k}_fast"] for k in ("wall_s", "train_s", "eval_s")}
            rows.append(row)
    return {"task": task, "profile": profile, "rows": rows}


def train_table(res: dict, steps: int, episodes: int):
    """`bench_train`'s result as the table `bench train` prints: wall, step and evaluation times of both paths."""
    from rich.table import Table

    table = Table(title=f"bench train ({res['task']}, {res['profile']} profile, {steps} steps + {episodes} episodes)")
    for col in ("policy", "wall s plain", "fast", "ratio", "s/step plain", "fast", "eval s plain", "fast", "peak RSS GB plain", "fast"):
        table.add_column(col)
    for r in res["rows"]:
        table.add_row(r["policy"], f"{r['wall_s_plain']:.1f}", f"{r['wall_s_fast']:.1f}", f"{r['wall_s_speedup']:.2f}x",
                      f"{r['s_per_step_plain']:.2f}", f"{r['s_per_step_fast']:.2f}", f"{r['eval_s_plain']:.1f}", f"{r['eval_s_fast']:.1f}",
                      f"{r['peak_rss_mb_plain'] / 1024:.2f}", f"{r['peak_rss_mb_fast'] / 1024:.2f}")
    return table
