"""The VRL3 training loop: optional stage 2 on demos, then stage 3 online, resumable (docs/vrl3.md#three-stages).

`train` reads as the stages: settings and inputs checked, the run restored or started, the demos into
replay and stage 2 on them, the online loop (`_online`: one `_train_episode` at a time, with
evaluations and checkpoints on their periods). `_Run` holds what the stages share and writes the
checkpoint, the snapshots and the log.
"""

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
from mbabench.experts.settings import ExpertSettings, record_settings, refuse_other_settings
from mbabench.experts.vrl3.agent import VRL3Agent
from mbabench.experts.vrl3.config import CHECKPOINT, LOG, SUCCESS_SUBSTEPS, VRL3Profile
from mbabench.experts.vrl3.replay import ReplayBuffer
from mbabench.experts.vrl3.rollout import _make_env, _pixels, demo_episodes, evaluate, load_demo_paths
from mbabench.io import append_parquet, atomic_path, ensure_dir, torch_load, torch_save
from mbabench.tasks import TaskSpec

_LOG_VALUES = ("return", "success", "success_rate", "critic_loss", "actor_loss", "q")


def train(spec: TaskSpec, out: Path, settings: ExpertSettings, device: str = "auto", resume: bool = True,
          demos: str | Path | list[dict] | None = None, seed: int = 1, console=None) -> Path:
    """Train VRL3 on one Adroit task with `settings` (`mbabench.experts.settings`: a profile with `--set vrl3.*`
    over it); returns `<out>/checkpoint.pt`. `demos` feed stage 2 and the replay buffer. `vrl3.snapshots`
    keeps a copy of the checkpoint at every evaluation (`<out>/snapshots/frame<N>.pt`, the first one right
    after stage 2), so `eval-expert` can score the agent along the way.

    Resumable: the checkpoint (every `checkpoint_every_frames` and at the end) holds networks,
    optimisers, counters and RNG states; after a resume the demos (if given) go back into the replay
    buffer, which is otherwise refilled online.
    """
    if spec.suite != "adroit":
        raise MbabenchError(f"{spec.id}: VRL3 is the Adroit expert")
    prof = settings.config
    dev = resolve_device(device)
    if prof.encoder_weights and not Path(prof.encoder_weights).is_file():
        raise MbabenchError(f"encoder weights not found: {prof.encoder_weights}")
    if isinstance(demos, (str, Path)) and not Path(demos).exists():
        raise MbabenchError(f"demos not found: {demos}")
    if isinstance(demos, (str, Path)):
        load_demo_paths(Path(demos), spec)  # a damaged or empty file is refused before the folder is written
    torch.manual_seed(seed)
    agent = VRL3Agent(spec.action_dim, spec.agent_pos_dim, prof, dev)
    fresh = not (resume and (Path(out) / CHECKPOINT).exists())
    if fresh and prof.encoder_weights:
        agent.encoder.load_pretrained(Path(prof.encoder_weights))  # a damaged file is refused before the folder is made
    run = _Run(spec, prof, ensure_dir(out), agent, np.random.default_rng(seed))
    _restore_or_start(run, settings, fresh)
    replay = ReplayBuffer(prof.replay_size, prof.nstep, prof.discount, run.rng)
    train_env = _make_env(spec)
    eval_env = _make_env(spec)
    try:
        if demos is not None:
            # On a resume too: VRL3 keeps the demos in the replay buffer through stage 3 (until FIFO eviction).
            for ep in demo_episodes(demos if isinstance(demos, list) else Path(demos), spec, seed):
                replay.add_episode(ep)
            if not run.counters["stage2_done"]:
                _stage2(run, replay)
        _online(run, replay, train_env, eval_env, console)
        run.save()
        run.flush()
    finally:
        train_env.close()
        eval_env.close()
    return run.checkpoint


@dataclasses.dataclass
class _Run:
    """What the stages of one training share, and its files: the checkpoint, the snapshots, the log."""

    spec: TaskSpec
    prof: VRL3Profile
    out: Path
    agent: VRL3Agent
    rng: np.random.Generator
    counters: dict = dataclasses.field(default_factory=lambda: {"frame": 0, "step": 0, "episode": 0, "stage2_done": False})
    rows: list = dataclasses.field(default_factory=list)

    @property
    def checkpoint(self) -> Path:
        return self.out / CHECKPOINT

    def save(self) -> None:
        torch_save({"task": self.spec.id, "profile": dataclasses.asdict(self.prof), "agent": self.agent.state(),
                    "counters": self.counters, "rng": rng_state(numpy_rng=self.rng)}, self.checkpoint)

    def snapshot(self) -> None:
        """The current checkpoint, kept as `snapshots/frame<N>.pt` (VRL3's `save_models`, at every eval)."""
        if self.prof.snapshots:
            self.save()
            with atomic_path(self.out / "snapshots" / f"frame{self.counters['frame']:08d}.pt") as tmp:
                shutil.copyfile(self.checkpoint, tmp)

    def log(self, kind: str, **values) -> None:
        c = self.counters
        self.rows.append({"task": self.spec.id, "kind": kind, "frame": c["frame"], "step": c["step"],
                          "episode": c["episode"], "wall_time": time.time(),
                          **{k: values.get(k, math.nan) for k in _LOG_VALUES}})

    def flush(self) -> None:
        if self.rows:
            append_parquet(self.out / LOG, self.rows)
            self.rows.clear()


def _restore_or_start(run: _Run, settings: ExpertSettings, fresh: bool) -> None:
    """Continue from the checkpoint (same task, settings that train the same thing) or start afresh (the
    pretrained encoder, if any, is loaded already); then record the settings (`expert_config.json`)."""
    path = run.checkpoint
    if not fresh:
        ckpt = torch_load(path, map_location="cpu")  # RNG states stay CPU tensors; load_state moves the rest
        if ckpt["task"] != run.spec.id:
            raise MbabenchError(f"{path} is a checkpoint of {ckpt['task']}, not {run.spec.id}")
        refuse_other_settings(path, ckpt["profile"], settings)
        run.agent.load_state(ckpt["agent"])
        run.counters = dict(ckpt["counters"])
        set_rng_state(ckpt["rng"], numpy_rng=run.rng)
        truncate_log(run.out / LOG, "frame", last=run.counters["frame"])  # rows written after that checkpoint will be redone
    else:
        (run.out / LOG).unlink(missing_ok=True)  # a fresh run starts a fresh log (every input checked above)
    record_settings(run.out, run.spec, settings)


def _stage2(run: _Run, replay: ReplayBuffer) -> None:
    """Offline updates on the demos in replay (VRL3's stage 2), logged once, then checkpointed."""
    for _ in range(run.prof.stage2_updates):
        metrics = run.agent.update(replay.sample(run.prof.batch_size, run.agent.device), stage=2)
    if run.prof.stage2_updates:
        run.log("stage2", **metrics)
    run.counters["stage2_done"] = True
    run.save()


def _online(run: _Run, replay: ReplayBuffer, train_env, eval_env, console) -> None:
    """Stage 3 up to `frames`: training episodes, an evaluation every `eval_every_frames` (and at the start
    and the end), a checkpoint every `checkpoint_every_frames`."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    prof, counters = run.prof, run.counters
    columns = [TextColumn(f"VRL3 {run.spec.id}"), BarColumn(), MofNCompleteColumn(), TextColumn("frames"),
               TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[status]}")]
    with Progress(*columns, console=console, transient=False) as progress:
        bar = progress.add_task("train", total=prof.frames, completed=counters["frame"], status="")
        last_eval = counters["frame"] // prof.eval_every_frames
        last_ckpt = counters["frame"] // prof.checkpoint_every_frames
        if counters["frame"] == 0:
            _evaluate(run, eval_env, seed=10_000)
        metrics: dict[str, float] = {}
        # a resumed run first refills its replay buffer (not checkpointed) with the restored policy
        min_replay = max(prof.min_replay_steps, len(replay) + min(prof.resume_refill_steps, counters["step"]))
        while counters["frame"] < prof.frames:
            metrics = _train_episode(run, replay, train_env, min_replay, metrics,
                                     lambda: progress.update(bar, completed=min(counters["frame"], prof.frames)))
            if counters["frame"] // prof.eval_every_frames > last_eval or counters["frame"] >= prof.frames:
                last_eval = counters["frame"] // prof.eval_every_frames
                res = _evaluate(run, eval_env, seed=10_000 + counters["frame"])
                progress.update(bar, status=f"eval success {res['success_rate']:.2f} return {res['return']:.2f}")
                run.flush()
            if counters["frame"] // prof.checkpoint_every_frames > last_ckpt:
                last_ckpt = counters["frame"] // prof.checkpoint_every_frames
                run.save()
                run.flush()


def _train_episode(run: _Run, replay: ReplayBuffer, env, min_replay: int, metrics: dict, on_step) -> dict:
    """One exploring episode into replay, updating every `update_every_steps` agent steps once the buffer
    holds a finished episode and `min_replay` steps; logged; returns the latest update's metrics. One
    "step" is one agent step = `action_repeat` frames; updates run from step 0."""
    prof, counters, spec = run.prof, run.counters, run.spec
    obs, _ = env.reset(seed=int(run.rng.integers(2**31)))
    ep = {"image": [_pixels(obs)], "sensor": [obs[C.AGENT_POS]], "action": [], "reward": [], "discount": []}
    ret, goal, done = 0.0, 0, False
    while not done:
        a = run.agent.act(ep["image"][-1], ep["sensor"][-1], std=prof.std)
        obs, r, terminated, truncated, info = env.step(a)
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
        if counters["step"] % prof.update_every_steps == 0 and replay.episodes and len(replay) >= min_replay:
            metrics = run.agent.update(replay.sample(prof.batch_size, run.agent.device), stage=3)
        on_step()
    replay.add_episode({k: np.asarray(v, dtype=np.uint8 if k == "image" else np.float32) for k, v in ep.items()})
    counters["episode"] += 1
    run.log("train", **{"return": ret, "success": float(goal > SUCCESS_SUBSTEPS[spec.name])}, **metrics)
    return metrics


def _evaluate(run: _Run, env, seed: int) -> dict[str, float]:
    """VRL3's evaluation of the current agent, logged and (with `snapshots`) kept as a snapshot."""
    res = evaluate(env, run.agent, run.spec, run.prof.eval_episodes, seed=seed)
    run.log("eval", **res)
    run.snapshot()
    return res
