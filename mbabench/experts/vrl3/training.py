"""The VRL3 training loop: optional stage 2 on demos, then stage 3 online, resumable (docs/vrl3.md#three-stages)."""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from mbabench import constants as C
from mbabench.checkpoint import rng_state, set_rng_state, truncate_log
from mbabench.devices import resolve_device
from mbabench.errors import MbabenchError
from mbabench.experts.vrl3.agent import VRL3Agent
from mbabench.experts.vrl3.config import CHECKPOINT, LOG, PROFILE_FILE, SUCCESS_SUBSTEPS, get_profile
from mbabench.experts.vrl3.replay import ReplayBuffer
from mbabench.experts.vrl3.rollout import _make_env, _pixels, demo_episodes, evaluate
from mbabench.io import append_parquet, atomic_path, ensure_dir, torch_load, torch_save, write_json
from mbabench.tasks import TaskSpec


def train(spec: TaskSpec, out: Path, profile: str = "cpu", budget: int | None = None, device: str = "auto",
          resume: bool = True, encoder_weights: str | Path | None = None, demos: str | Path | list[dict] | None = None,
          seed: int = 1, console=None, stage2_updates: int | None = None, stage2_bc_weight: float | None = None,
          eval_every_frames: int | None = None, snapshots: bool = False) -> Path:
    """Train VRL3 on one Adroit task; returns `<out>/checkpoint.pt`. `budget` overrides the profile's frames,
    `stage2_updates` its offline updates on the demos, `stage2_bc_weight` the BC term of those updates,
    `eval_every_frames` its evaluation period.
    `snapshots` keeps a copy of the checkpoint at every evaluation (`<out>/snapshots/frame<N>.pt`, the
    first one right after stage 2), so `eval-expert` can score the agent along the way.

    Resumable: the checkpoint (every `checkpoint_every_frames` and at the end) holds networks,
    optimisers, counters and RNG states; after a resume the demos (if given) go back into the replay
    buffer, which is otherwise refilled online.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    if spec.suite != "adroit":
        raise MbabenchError(f"{spec.id}: VRL3 is the Adroit expert")
    prof = get_profile(profile, frames=budget, encoder_weights=str(encoder_weights) if encoder_weights else None,
                       stage2_updates=stage2_updates, stage2_bc_weight=stage2_bc_weight,
                       eval_every_frames=eval_every_frames)
    dev = resolve_device(device)
    if prof.eval_every_frames < 1 or prof.frames < 1 or prof.stage2_updates < 0:
        raise MbabenchError("--frames and --eval-every must be positive, --stage2-updates non-negative")
    if prof.encoder_weights and not Path(prof.encoder_weights).is_file():
        raise MbabenchError(f"encoder weights not found: {prof.encoder_weights}")
    if isinstance(demos, (str, Path)) and not Path(demos).exists():
        raise MbabenchError(f"demos not found: {demos}")
    out = ensure_dir(out)
    ckpt_path = out / CHECKPOINT
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    agent = VRL3Agent(spec.action_dim, spec.agent_pos_dim, prof, dev)
    counters = {"frame": 0, "step": 0, "episode": 0, "stage2_done": False}
    if resume and ckpt_path.exists():
        ckpt = torch_load(ckpt_path, map_location="cpu")  # RNG states stay CPU tensors; load_state moves the rest
        if ckpt["task"] != spec.id:
            raise MbabenchError(f"{ckpt_path} is a checkpoint of {ckpt['task']}, not {spec.id}")
        old = ckpt["profile"].get("name")
        if (ckpt["profile"].get("hidden_dim"), ckpt["profile"].get("feature_dim")) != (prof.hidden_dim, prof.feature_dim):
            raise MbabenchError(f"{ckpt_path} was trained with the {old!r} profile's network sizes; "
                                f"resume with --profile {old} or start over with --no-resume")
        agent.load_state(ckpt["agent"])
        counters = dict(ckpt["counters"])
        set_rng_state(ckpt["rng"], numpy_rng=rng)
        truncate_log(out / LOG, "frame", last=counters["frame"])  # rows written after that checkpoint will be redone
    else:
        if prof.encoder_weights:
            agent.encoder.load_pretrained(Path(prof.encoder_weights))
        (out / LOG).unlink(missing_ok=True)  # a fresh run starts a fresh log (every input checked above)
    write_json(out / PROFILE_FILE, {"task": spec.id, **dataclasses.asdict(prof)})

    def save() -> None:
        torch_save({"task": spec.id, "profile": dataclasses.asdict(prof), "agent": agent.state(),
                    "counters": counters, "rng": rng_state(numpy_rng=rng)}, ckpt_path)

    def snapshot() -> None:
        """The current checkpoint, kept as `snapshots/frame<N>.pt` (VRL3's `save_models`, at every eval)."""
        if snapshots:
            save()
            with atomic_path(out / "snapshots" / f"frame{counters['frame']:08d}.pt") as tmp:
                shutil.copyfile(ckpt_path, tmp)

    log_rows: list[dict] = []

    def log(kind: str, **values) -> None:
        log_rows.append({"task": spec.id, "kind": kind, "frame": counters["frame"], "step": counters["step"],
                         "episode": counters["episode"], "wall_time": time.time(),
                         **{k: values.get(k, math.nan) for k in ("return", "success", "success_rate",
                                                                  "critic_loss", "actor_loss", "q")}})

    def flush() -> None:
        if log_rows:
            append_parquet(out / LOG, log_rows)
            log_rows.clear()

    replay = ReplayBuffer(prof.replay_size, prof.nstep, prof.discount, rng)
    train_env = _make_env(spec)
    eval_env = _make_env(spec)
    try:
        if demos is not None:
            # On a resume too: VRL3 keeps the demos in the replay buffer through stage 3 (until FIFO eviction).
            for ep in demo_episodes(demos if isinstance(demos, list) else Path(demos), spec, seed):
                replay.add_episode(ep)
        if demos is not None and not counters["stage2_done"]:
            for i in range(prof.stage2_updates):
                metrics = agent.update(replay.sample(prof.batch_size, agent.device), stage=2)
            if prof.stage2_updates:
                log("stage2", **metrics)
            counters["stage2_done"] = True
            save()
        # Stage 3. One "step" = one agent step = action_repeat frames; updates every 2 steps from step 0.
        columns = [TextColumn(f"VRL3 {spec.id}"), BarColumn(), MofNCompleteColumn(), TextColumn("frames"),
                   TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[status]}")]
        with Progress(*columns, console=console, transient=False) as progress:
            bar = progress.add_task("train", total=prof.frames, completed=counters["frame"], status="")
            last_eval = counters["frame"] // prof.eval_every_frames
            last_ckpt = counters["frame"] // prof.checkpoint_every_frames
            if counters["frame"] == 0:
                res = evaluate(eval_env, agent, spec, prof.eval_episodes, seed=10_000)
                log("eval", **res)
                snapshot()
            metrics: dict[str, float] = {}
            # a resumed run first refills its replay buffer (not checkpointed) with the restored policy
            min_replay = max(prof.min_replay_steps, len(replay) + min(prof.resume_refill_steps, counters["step"]))
            while counters["frame"] < prof.frames:
                obs, _ = train_env.reset(seed=int(rng.integers(2**31)))
                ep = {"image": [_pixels(obs)], "sensor": [obs[C.AGENT_POS]], "action": [], "reward": [], "discount": []}
                ret, goal, done = 0.0, 0, False
                while not done:
                    a = agent.act(ep["image"][-1], ep["sensor"][-1], std=prof.std)
                    obs, r, terminated, truncated, info = train_env.step(a)
                    done = terminated or truncated
                    ep["image"].append(_pixels(obs))
                    ep["sensor"].append(obs[C.AGENT_POS])
                    ep["action"].append(a)
                    ep["reward"].append(r)
                    ep["discount"].append(0.0 if terminated else 1.0)
                    ret += r
                    goal += info["goal_achieved_substeps"]
                    counters["step"] += 1
                    counters["frame"] += spec.action_repeat
                    # VRL3 samples only finished episodes; the first update waits for one (and min_replay_steps).
                    if (counters["step"] % prof.update_every_steps == 0 and replay.episodes
                            and len(replay) >= min_replay):
                        metrics = agent.update(replay.sample(prof.batch_size, agent.device), stage=3)
                    progress.update(bar, completed=min(counters["frame"], prof.frames))
                replay.add_episode({k: np.asarray(v, dtype=np.uint8 if k == "image" else np.float32)
                                    for k, v in ep.items()})
                counters["episode"] += 1
                log("train", **{"return": ret, "success": float(goal > SUCCESS_SUBSTEPS[spec.name])}, **metrics)
                if counters["frame"] // prof.eval_every_frames > last_eval or counters["frame"] >= prof.frames:
                    last_eval = counters["frame"] // prof.eval_every_frames
                    res = evaluate(eval_env, agent, spec, prof.eval_episodes, seed=10_000 + counters["frame"])
                    log("eval", **res)
                    progress.update(bar, status=f"eval success {res['success_rate']:.2f} return {res['return']:.2f}")
                    snapshot()
                    flush()
                if counters["frame"] // prof.checkpoint_every_frames > last_ckpt:
                    last_ckpt = counters["frame"] // prof.checkpoint_every_frames
                    save()
                    flush()
        save()
        flush()
    finally:
        train_env.close()
        eval_env.close()
    return ckpt_path
