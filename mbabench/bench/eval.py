"""`mbabench bench eval`: one run's checkpoint evaluated three ways, same episodes and seeds:

* `batched`: the episodes side by side in a synchronous vector env, one policy call per chunk (ours);
* `every_frame`: batched, but every step's observation rendered (before the evaluator skipped the
  frames the policy never reads);
* `sequential`: the same episodes one after another in one env, one policy call per episode and
  chunk, as DP3's runner does;
* `async`: batched, with the envs stepped (and rendered) in one process each (`eval.vector=async`),
  which can only help with more than one core.

Episode k has the same reset seed and its own noise generator in every mode (`evaluate`), so the
scores should agree episode by episode; the report says whether they do.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from mbabench import constants as C
from mbabench.errors import MbabenchError

MODES = ("batched", "every_frame", "sequential", "async")


def bench_eval(run: Path, episodes: int = 20, modes: tuple[str, ...] = MODES, device: str = "auto") -> dict:
    from mbabench.checkpoint import load_ema_policy
    from mbabench.devices import resolve_device
    from mbabench.evaluate import EvalEnvs, evaluate
    from mbabench.precision import resolve_precision

    if episodes < 1:
        raise MbabenchError(f"--episodes must be at least 1, got {episodes}")
    run = Path(run)
    if not (run / C.RUN_CHECKPOINT).exists():
        raise MbabenchError(f"{run}: no {C.RUN_CHECKPOINT}")
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise MbabenchError(f"unknown mode(s) {', '.join(unknown)}; choose from {', '.join(MODES)}")
    dev = resolve_device(device)
    policy, config, profile, spec, _ = load_ema_policy(run, dev)
    precision = resolve_precision(profile.training.precision, dev)
    base = dataclasses.replace(profile.eval, protocol="mbabench", episodes=episodes)
    kw = {"device": dev, "use_pc_color": profile.dp3.use_pc_color, "precision": precision}
    out: dict = {"run": str(run), "task": spec.id, "policy": config["policy"], "episodes": episodes, "modes": {}}
    for mode in modes:
        t0 = time.perf_counter()
        if mode == "sequential":
            rows = []
            with EvalEnvs(spec, base) as envs:  # one env for all episodes, as DP3
                for k in range(episodes):
                    o = evaluate(policy, spec, dataclasses.replace(base, seed_base=base.seed_base + k), episodes=1, envs=envs, **kw)
                    rows.append(o.episodes[0])
        else:
            cfg = dataclasses.replace(base, vector="async" if mode == "async" else "sync")
            rows = evaluate(policy, spec, cfg, skip_unread_frames=mode != "every_frame", **kw).episodes
        successes = [bool(r["success"]) for r in rows]
        out["modes"][mode] = {"wall_s": time.perf_counter() - t0, "success_rate": sum(successes) / episodes,
                              "successes": successes, "returns": [float(r["return"]) for r in rows],
                              "steps": [int(r["steps"]) for r in rows]}
    m = out["modes"]
    if "batched" in m:
        for mode in m:
            m[mode]["wall_vs_batched"] = m[mode]["wall_s"] / m["batched"]["wall_s"]
            # The same episodes: each one's outcome, length and return (a continuous check: two modes
            # that played different scenes or actions would not agree on it even when nothing succeeds).
            m[mode]["same_episodes_as_batched"] = (m[mode]["successes"] == m["batched"]["successes"]
                                                   and m[mode]["steps"] == m["batched"]["steps"])
            m[mode]["max_return_diff_vs_batched"] = max(abs(a - b) for a, b in zip(m[mode]["returns"], m["batched"]["returns"]))
    return out


def eval_table(res: dict, episodes: int):
    """`bench_eval`'s result as the table `bench eval` prints: per mode the wall time, score and agreement."""
    from rich.table import Table

    table = Table(title=f"bench eval ({res['task']} {res['policy']}, {episodes} episodes)")
    for col in ("mode", "wall s", "vs batched", "success", "same episodes as batched", "max |Δ return|"):
        table.add_column(col)
    for mode, r in res["modes"].items():
        table.add_row(mode, f"{r['wall_s']:.1f}", f"{r.get('wall_vs_batched', float('nan')):.2f}x", f"{r['success_rate']:.0%}",
                      str(r.get("same_episodes_as_batched", "")), f"{r.get('max_return_diff_vs_batched', float('nan')):.3g}")
    return table
