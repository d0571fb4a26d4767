"""The GPU check (`scripts/gpu-check.sh`): one short, prepared measurement of the four policies at the
`paper` profile on one GPU, sized to finish within ~8 minutes on an A100/H100-class card.

Prints, per policy: train-step time in fp32 and bf16 (and bf16 with `training.compile`, where it
works), peak GPU memory, predict latency per chunk, the MBA/base latency ratios (paper: 2.06x for
DP), and the wall time of one 20-episode evaluation (DP3, untrained, so every episode runs its full
length), after a tiny run trained and resumed from its checkpoint on the device (what every
preempted GPU run does). `--tiny` runs the same code on CPU at the `smoke` profile in well under a minute (what
the test suite runs), so the script is known to work before a GPU is at hand.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="CPU, smoke profile, tiny batch: checks the script itself")
    ap.add_argument("--device", default=None, help="default: cuda (cpu with --tiny)")
    ap.add_argument("--task", default="metaworld/drawer-open")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--episodes", type=int, default=None, help="episodes of the timed evaluation (default 20; 2 with --tiny)")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)

    import torch

    from mbabench.bench.policy import bench_policy

    device = args.device or ("cpu" if args.tiny else "cuda")
    if device.startswith("cuda") and not torch.cuda.is_available():
        print("gpu-check: no CUDA device here (use --tiny to check the script on CPU)", file=sys.stderr)
        return 2
    config = "smoke" if args.tiny else "paper"
    if args.tiny:  # a check of the script, not a measurement: one thread cannot stall on a busy core's barrier
        torch.set_num_threads(1)
    repeats = args.repeats or (1 if args.tiny else 5)
    batch = 2 if args.tiny else None
    tiny_ov = {"dp.image_size": "16", "dp.crop_size": "14"} if args.tiny else {}
    out: dict = {"device": device, "config": config, "variants": {}}
    name = torch.cuda.get_device_name(device) if device.startswith("cuda") else "cpu"
    print(f"gpu-check on {name} ({config} profile, torch {torch.__version__})", flush=True)
    variants = {"fp32": {"training.precision": "fp32"}, "bf16": {"training.precision": "bf16"},
                "bf16+compile": {"training.precision": "bf16", "training.compile": "true"}}
    if args.tiny:  # a CPU compile takes tens of seconds: the tiny check leaves it out
        del variants["bf16+compile"]
    for label, ov in variants.items():
        t0 = time.perf_counter()
        try:
            res = bench_policy(device, config, args.task, batch_size=batch, repeats=repeats, overrides={**ov, **tiny_ov})
        except Exception as e:  # compile can fail where no compiler / Triton is present: say so, go on
            print(f"{label}: failed ({type(e).__name__}: {str(e).splitlines()[0][:160]})", flush=True)
            out["variants"][label] = {"error": str(e)[:500]}
            continue
        out["variants"][label] = res
        print(f"\n{label} (fast path; plain = fp32 eager reference), {time.perf_counter() - t0:.0f} s:")
        print(f"  {'policy':8s} {'params':>9s} {'train ms plain':>14s} {'train ms':>9s} {'infer ms plain':>14s} {'infer ms':>9s} {'peak MB':>8s}")
        for r in res["rows"]:
            print(f"  {r['policy']:8s} {r['parameters'] / 1e6:8.1f}M {r['train_step_ms_plain']:14.1f} {r['train_step_ms_fast']:9.1f} "
                  f"{r['infer_ms_plain']:14.1f} {r['infer_ms_fast']:9.1f} {r['peak_memory_mb_fast']:8.0f}")
        for k, v in res["ratios"].items():
            if "inference" in k:
                print(f"  {k}: {v:.2f}x (paper, DP: {res['paper']['ratio']:.2f}x)")
        print(flush=True)
    out["resume"] = _resume_check(device, args.task)
    r = out["resume"]
    print(f"resume: a {r['policy']} run trained, checkpointed and resumed on {r['hardware']}: "
          f"{'ok' if r['ok'] else 'FAILED (the resumed result differs)'} ({r['wall_s']:.1f} s)", flush=True)
    out["evaluation"] = _timed_evaluation(device, config, args.task, args.episodes or (2 if args.tiny else 20), args.tiny)
    e = out["evaluation"]
    print(f"evaluation: {e['episodes']} episodes of {e['policy']} ({e['precision']}) side by side: {e['wall_s']:.1f} s "
          f"({e['steps']} env steps each)", flush=True)
    if args.json:
        from pathlib import Path

        from mbabench.io import write_json

        write_json(Path(args.json), out)
    print("gpu-check: done")
    return 0


def _resume_check(device: str, task: str) -> dict:
    """A tiny run trained on `device` to its checkpoint, then resumed from it, as every preempted or
    retried GPU run is (the checkpoint's RNG states restored on this device). Synthetic demos."""
    import tempfile
    from pathlib import Path

    from mbabench import constants as C
    from mbabench.demos.synthetic import write_synthetic_store
    from mbabench.results import RunResult
    from mbabench.train import train_run

    overrides = {"training.num_epochs": "1", "training.max_steps_per_epoch": "2", "eval.episodes": "1",
                 "eval.max_steps": "8", "eval.video_episodes": "0"}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        data, out = Path(tmp) / "data", Path(tmp) / "runs"
        write_synthetic_store(data, task)
        kwargs = dict(profile="smoke", out=out, demos=data, overrides=overrides, device=device, progress=False)
        folder = train_run(task, "dp3_mba", 0, **kwargs)
        first = RunResult.read(folder)
        (folder / C.RUN_RESULT).unlink()  # unfinished again: the next call resumes from the checkpoint
        train_run(task, "dp3_mba", 0, **kwargs)
        resumed = RunResult.read(folder)
    return {"policy": "dp3_mba", "ok": resumed.top5_success == first.top5_success, "hardware": resumed.hardware,
            "wall_s": time.perf_counter() - t0}


def _timed_evaluation(device: str, config: str, task: str, episodes: int, tiny: bool) -> dict:
    import dataclasses

    import torch

    from mbabench.bench.policy import _fit_arrays
    from mbabench.evaluate import evaluate
    from mbabench.policies import build_policy
    from mbabench.precision import resolve_precision
    from mbabench.profiles import resolve_profile
    from mbabench.tasks import get_task

    spec = get_task(task)
    profile = resolve_profile(config)
    precision = resolve_precision("bf16", torch.device(device))
    torch.manual_seed(0)
    policy = build_policy("dp3", spec.action_dim, spec.agent_pos_dim, profile)
    policy.fit_normalizer(_fit_arrays(spec))
    policy.to(device).eval()
    cfg = dataclasses.replace(profile.eval, episodes=episodes, max_steps=16 if tiny else None)
    t0 = time.perf_counter()
    outcome = evaluate(policy, spec, cfg, device=device, precision=precision)
    return {"policy": "dp3", "episodes": episodes, "precision": precision, "wall_s": time.perf_counter() - t0,
            "steps": int(max(r["steps"] for r in outcome.episodes)), "success_rate": outcome.success_rate}


if __name__ == "__main__":
    sys.exit(main())
