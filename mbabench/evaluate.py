"""One evaluation protocol for every policy: DP3's multistep rollout, with the episodes run as a batch.

DP3's `MultiStepWrapper` (docs/protocol.md#data-layout-and-training-windows): the policy sees the last `n_obs_steps` = 2
observations (at reset the first is repeated), predicts a chunk and the env executes
`n_action_steps` = 8 of it; an episode ends at the env's end or after `spec.eval_steps` env steps.
An episode's score follows its task's success rule (`spec.success`, or `spec.success_dp3` under
the dp3 protocol where DP3's runner differs), looked up in `SCORING`: `any_step` (MetaWorld) =
success at any inspected step, `end_of_episode` (Adroit, DexArt) = the flag at the episode's end.

Two protocols:
* `mbabench` (default): episode k resets with seed `seed_base + k` and the policy's sampling noise
  comes from its own generator seeded with `seed_base + k`, so the same checkpoint always gets the
  same score, and an episode plays out the same alone or in a batch; every env step is inspected.
* `dp3`: DP3's behaviour. Resets are unseeded (each env's own `np_random`, seeded by gymnasium from
  OS entropy; DP3's MetaWorld draws from the global `np.random` seeded by the training seed instead:
  statistically the same scenes, not the same ones), the policy noise comes from torch's global RNG, and only the last
  `n_obs_steps` (2) steps of each chunk are inspected (DP3's info deque of length n_obs_steps + 1 returns
  n_obs_steps entries); for Adroit the score is the mean of those flags at the episode's end (0, 0.5 or
  1 at 2, `mean_of_last_two`), as DP3's Adroit runner.

Frames nobody reads are not rendered: the policy reads the last `n_obs_steps` observations before
each chunk, so of a chunk's `n_action_steps` env steps only the last `n_obs_steps` need the camera
(2 of 8 in DP and DP3), and only the keys the policy reads (no point cloud for DP). The other steps
ask the env (`observe_keys`, suite contract) to skip them; everything else (state, object pose,
success, rewards, videos, the motion log) is computed every step as before, and the policy gets the
same observations (`tests/test_evaluate_skip.py`). This holds under the dp3 protocol too: DP3's
deque quirk is about the *success flags* it inspects; its MultiStepWrapper also stacks only the last
`n_obs_steps` observations. DexArt renders every frame (its cloud sampling draws from the env's random
stream, which a skipped frame would shift).

Deviation: DP3 runs the 20 episodes one after another in one env; we run them side by side in a
gymnasium vector env with one batched policy call per chunk (same episodes, far faster:
`mbabench bench eval` measures both on one checkpoint, docs/measurements.md#speed-bench-policy-bench-eval).

What an evaluation shows besides its score (none of it touches what the policy observes):
* for MBA policies, every chunk's predicted object motion next to the object's actual poses
  (`mbabench.motion`): the motion log rows and the mean translation / rotation error;
* `video_episodes=k`: an MP4 of each of the first k episodes (`mbabench.video`), rendered by a
  second camera of the suite (`video_frame`), never by the observation camera.

The pieces: `ObservationStack` (DP3's step stacking, one stack per env of the batch), `RolloutRecorder`
(the poses and predicted motion that feed both the motion log and the videos), `_Rollout` (reset,
then chunk after chunk), `_Episodes` (each episode's tally and inspected flags) and `_UnreadFrames`.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np
import torch

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.profiles import PROTOCOLS, EvalConfig
from mbabench.tasks import TaskSpec


def make_env(spec: TaskSpec, **kwargs):
    """The suite's env (module-level so tests can substitute a toy env)."""
    from mbabench.suites import make_env as suite_make_env

    return suite_make_env(spec, **kwargs)


def _any_step(ever: bool, last: list[bool]) -> float:
    return float(ever)


def _last_flag(ever: bool, last: list[bool]) -> float:
    return float(last[-1]) if last else 0.0


def _mean_of_last_two(ever: bool, last: list[bool]) -> float:
    """DP3's Adroit score: the mean of the flags its wrapper returns at the episode's end, the last
    `n_obs_steps` (2 by default, hence the rule's name; `last` holds exactly those under the dp3 protocol)."""
    return float(np.mean(last)) if last else 0.0


# An episode's score, keyed by (success rule, protocol), from `ever` (success at any inspected step)
# and `last` (the inspected flags of the episode's last chunk).
SCORING: dict[tuple[str, str], Callable[[bool, list[bool]], float]] = {
    ("any_step", "mbabench"): _any_step,
    ("any_step", "dp3"): _any_step,
    ("end_of_episode", "mbabench"): _last_flag,
    ("end_of_episode", "dp3"): _last_flag,  # DP3's DexArt runner reads is_eval_done after the last step
    ("mean_of_last_two", "dp3"): _mean_of_last_two,  # DP3's Adroit runner (`success_dp3: mean_of_last_two`)
}


def success_rule(spec: TaskSpec, protocol: str) -> str:
    """The rule that scores `spec`'s episodes under `protocol` (tasks.yaml `success`, `success_dp3`)."""
    return (spec.success_dp3 or spec.success) if protocol == "dp3" else spec.success


@dataclasses.dataclass
class EvalOutcome:
    success_rate: float
    mean_return: float
    episodes: list[dict]  # {episode, seed, success, return, steps}
    eval_time_s: float
    protocol: str
    motion: list[dict] = dataclasses.field(default_factory=list)  # MBA: one row per chunk (results.MOTION_COLUMNS less epoch)
    motion_translation_error: float = float("nan")  # m, mean over every known predicted frame (NaN: no object head)
    motion_rotation_error_deg: float = float("nan")
    videos: list = dataclasses.field(default_factory=list)  # Paths of the written MP4s, episode order


def episode_seeds(n: int, config: EvalConfig) -> list[int]:
    """Reset seeds of the n evaluation episodes (-1 = unseeded, dp3 protocol)."""
    if config.protocol == "dp3":
        return [-1] * n
    return [config.seed_base + k for k in range(n)]


def policy_obs(stack: dict[str, np.ndarray], keys: tuple[str, ...], device: torch.device, use_pc_color: bool = False) -> dict[str, torch.Tensor]:
    """Stacked env observations (B, To, ...) -> the policy's input, formatted as `DemoDataset` items."""
    from mbabench.demos.dataset import format_obs

    return {key: torch.from_numpy(format_obs(key, stack[key], use_pc_color)).to(device) for key in keys}


def env_kwargs(spec: TaskSpec, config: EvalConfig) -> dict:
    """What an evaluation env is built with. The dp3 protocol lives mostly in the rollout loop
    (unseeded resets, the deque quirk); what only the env can do, it does under its own `protocol`
    argument, passed where the suite has that protocol: DexArt's relaxed thresholds and bucket early
    stop (docs/protocol.md#dexart-in-dp3s-fork), Adroit's 0 / 0.5 / 1 `episode_score`. MetaWorld has no env-side DP3 option."""
    from mbabench.suites import env_protocols

    kwargs: dict = {"num_points": config.num_points}
    if config.protocol != "mbabench" and config.protocol in env_protocols(spec):
        kwargs["protocol"] = config.protocol
    return kwargs


def _make_vector_env(spec: TaskSpec, n: int, config: EvalConfig):
    import gymnasium

    kwargs = env_kwargs(spec, config)
    fns = [lambda: make_env(spec, **kwargs) for _ in range(n)]
    if config.vector == "async":
        # spawn, not fork: a forked child inherits the parent's EGL and OpenMP state and hangs building its
        # GL context (measured: no step in 100 s); spawned children start clean (cloudpickle carries fns).
        return gymnasium.vector.AsyncVectorEnv(fns, context="spawn")
    return gymnasium.vector.SyncVectorEnv(fns)


def _observe_keys(env, keys) -> bool:
    """Tell every sub-env of `env` which camera keys its next steps compute (None = all); False
    where the suite cannot skip frames (DexArt, test envs), so the caller renders every frame."""
    if not all(env.call("has_wrapper_attr", "observe_keys")):
        return False
    env.call("observe_keys", keys)
    return True


def _video_frames(env, which: list[int], size: int) -> dict:
    """The suite's `video_frame` of the listed sub-envs of a vector env."""
    try:
        if hasattr(env, "envs"):  # SyncVectorEnv: only the recorded envs render
            return {i: env.envs[i].unwrapped.video_frame(size) for i in which}
        frames = env.call("video_frame", size)  # AsyncVectorEnv: every env renders, the others are dropped
        return {i: frames[i] for i in which}
    except AttributeError:
        raise MbabenchError("this suite's env cannot render rollout videos (it has no video_frame)") from None


class EvalEnvs:
    """The evaluation's vector env, built on first use and kept for a run's later evaluations.

    Building 10-20 simulator envs (a GL context and a scene each) took ~1.5 s per env here, as long
    as rendering 100 steps; a training run evaluates several times with the same settings. Episodes
    are unaffected: every evaluation resets every env (seeded, under the mbabench protocol); DP3 too
    keeps one env runner for the whole run. Use as a context manager, or `close()` it.
    """

    def __init__(self, spec: TaskSpec, config: EvalConfig):
        self.spec, self.config = spec, config
        self._env, self._n = None, 0

    def get(self, n: int):
        if self._env is None or self._n != n:
            self.close()
            self._env, self._n = _make_vector_env(self.spec, n, self.config), n
        return self._env

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None

    def __enter__(self) -> "EvalEnvs":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ObservationStack:
    """The vectorised counterpart of DP3's `MultiStepWrapper` observation stacking: per env, the last
    `n_obs_steps` observations of each key the policy reads (B, To, ...), the reset's repeated."""

    def __init__(self, obs: dict, keys, n_obs_steps: int):
        self.keys = keys
        self.stack = {k: np.repeat(obs[k][:, None], n_obs_steps, axis=1) for k in keys}

    def push(self, i: int, obs: dict) -> None:
        """Env `i`'s newest observation in, its oldest out."""
        for k in self.keys:
            self.stack[k][i, :-1] = self.stack[k][i, 1:]
            self.stack[k][i, -1] = obs[k][i]

    def policy_input(self, device: torch.device, use_pc_color: bool) -> dict[str, torch.Tensor]:
        return policy_obs(self.stack, self.keys, device, use_pc_color)


class RolloutRecorder:
    """What an evaluation shows besides its score, fed at reset, at every chunk and after every step:
    the object's actual pose at every env time and each chunk's predicted object motion (the motion
    log of every episode), and the video frames of the first `n_video` episodes, which draw the same
    poses and predictions (`mbabench.video.EpisodeRecorder`)."""

    def __init__(self, n: int, n_video: int, has_pose: bool, n_obs_steps: int, lead: int, video_size: int):
        from mbabench.video import EpisodeRecorder

        self.n_obs_steps, self.lead, self.has_pose, self.video_size = n_obs_steps, lead, has_pose, video_size
        self.tracks: list[list[np.ndarray]] = [[] for _ in range(n)]
        self.predicted: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(n)]
        self.videos = [EpisodeRecorder(n_obs_steps, lead) for _ in range(n_video)]

    def _pose(self, i: int) -> np.ndarray:
        return self.tracks[i][-1] if self.has_pose else np.full(7, np.nan)

    def frames(self, env, active: np.ndarray | None = None) -> dict:
        """The video frames of the recorded episodes still running (all at reset), taken before
        autoreset can move them."""
        if not self.videos:
            return {}
        return _video_frames(env, [i for i in range(len(self.videos)) if active is None or active[i]], self.video_size)

    def observed(self, i: int, obs: dict, frame=None, success: bool = False) -> None:
        """Episode `i`'s pose after reset or a step, and its video frame if it is recorded."""
        if self.has_pose:
            self.tracks[i].append(obs[C.OBJECT_POSE][i].astype(np.float64))
        if frame is not None:
            self.videos[i].add_frame(frame, self._pose(i), success)

    def chunk(self, i: int, step: int, motion: np.ndarray) -> None:
        """The object motion the policy predicted for episode `i`'s chunk starting at `step`."""
        self.predicted[i].append((step, motion))
        if i < len(self.videos):
            self.videos[i].add_chunk(step, motion)

    def motion_rows(self) -> list[dict]:
        """One row per chunk: the prediction against the poses the object took (`mbabench.motion`)."""
        from mbabench.motion import chunk_record

        return [{"episode": k, "chunk": c, **chunk_record(pred, np.stack(self.tracks[k]), step, self.n_obs_steps, self.lead)}
                for k in range(len(self.tracks)) for c, (step, pred) in enumerate(self.predicted[k])]

    def write_videos(self, video_dir, prefix: str, success_any: bool) -> list:
        from pathlib import Path

        return [video.finish(Path(video_dir) / f"{prefix}episode{k:02d}.mp4", success_any=success_any)
                for k, video in enumerate(self.videos)]


class _UnreadFrames:
    """Asks the envs to skip the camera keys of the steps whose observations no chunk reads (all but
    a chunk's last `n_obs_steps`), where the suite can (`observe_keys`)."""

    def __init__(self, env, keys, n_obs_steps: int, n_action_steps: int, enabled: bool):
        self.env, self.keys = env, tuple(keys)
        self.read_from = max(0, n_action_steps - n_obs_steps)  # the steps the next chunk reads: the last To
        self.observed = None  # what the envs compute now (None = every key)
        self.skipping = enabled and self.read_from > 0 and _observe_keys(env, None)

    def before_step(self, j: int) -> None:
        """Set what step `j` of a chunk computes."""
        wanted = self.keys if j >= self.read_from else ()
        if self.skipping and wanted != self.observed:
            _observe_keys(self.env, wanted)
            self.observed = wanted

    def restore(self) -> None:
        if self.skipping and self.observed is not None:
            _observe_keys(self.env, None)  # a kept env starts its next evaluation complete


class _Episodes:
    """Every episode's running tally: still running, env steps, return, and the success flags its
    protocol inspects."""

    def __init__(self, n: int, dp3: bool, n_obs_steps: int):
        self.dp3, self.n_obs_steps = dp3, n_obs_steps
        self.active = np.ones(n, dtype=bool)
        self.steps = np.zeros(n, dtype=np.int64)
        self.returns = np.zeros(n)
        self.success_any = np.zeros(n, dtype=bool)
        self.last_flags: list[list[bool]] = [[] for _ in range(n)]  # inspected flags of each env's latest chunk
        # dp3: DP3's MultiStepWrapper keeps the info of the last n_obs_steps + 1 steps in a deque that only
        # a reset clears and returns its last n_obs_steps after each chunk; so (at 2) an episode that ends
        # on a chunk's first step is judged on that step and the previous chunk's last one
        self.tail: list[list[bool]] = [[] for _ in range(n)]

    def end_chunk(self, flags: list[list[bool]]) -> None:
        """Inspect the success flags of the chunk just played (`flags[i]`: env i's, one per step)."""
        for i, chunk_flags in enumerate(flags):
            if chunk_flags:
                self.tail[i] = (self.tail[i] + chunk_flags)[-self.n_obs_steps:]
                inspected = self.tail[i] if self.dp3 else chunk_flags
                self.success_any[i] |= any(inspected)
                self.last_flags[i] = inspected

    def scores(self, score: Callable[[bool, list[bool]], float]) -> np.ndarray:
        """Each episode's score under its task's rule (`SCORING`)."""
        return np.array([score(bool(ever), last) for ever, last in zip(self.success_any, self.last_flags)], dtype=np.float64)


@torch.no_grad()
def evaluate(policy, spec: TaskSpec, config: EvalConfig, episodes: int | None = None, device: str | torch.device = "cpu",
             use_pc_color: bool = False, video_episodes: int | None = None, video_dir=None,
             video_prefix: str = "", precision: str = "fp32", envs: "EvalEnvs | None" = None,
             skip_unread_frames: bool = True) -> EvalOutcome:
    """Roll out `episodes` (default config.episodes) episodes of `policy` (already in eval mode) in parallel.

    With `video_episodes` (default config.video_episodes) > 0 and a `video_dir`, the first
    episodes are also written to `<video_dir>/<video_prefix>episode<kk>.mp4` (two digits). `precision` is the
    profile's `training.precision` (already resolved); `envs` keeps the vector env between calls
    (the trainer's evaluations), else one is built and closed here. `skip_unread_frames=False`
    renders every step's observation (the same results, slower; for tests and `bench eval`).
    """
    from mbabench.motion import mean_errors

    n = config.episodes if episodes is None else episodes  # 0 is refused, not read as "the default"
    if n < 1:
        raise MbabenchError(f"episodes must be >= 1, got {n}")
    t0 = time.time()
    seeds = episode_seeds(n, config)
    n_video = min(n, config.video_episodes if video_episodes is None else video_episodes) if video_dir is not None else 0
    env = _make_vector_env(spec, n, config) if envs is None else envs.get(n)
    rollout = _Rollout(policy, env, spec, config, seeds, torch.device(device), precision, use_pc_color)
    unread = _UnreadFrames(env, policy.obs_keys, policy.n_obs_steps, policy.n_action_steps, skip_unread_frames)
    try:
        record, tally = rollout.run(n_video, unread)
    finally:
        if envs is None:
            env.close()
        else:
            unread.restore()
    rule = success_rule(spec, config.protocol)
    success = tally.scores(SCORING[(rule, config.protocol)])
    rows = [{"episode": k, "seed": int(seeds[k]), "success": float(success[k]), "return": float(tally.returns[k]),
             "steps": int(tally.steps[k])} for k in range(n)]
    motion = record.motion_rows()
    trans, rot = mean_errors(motion)
    videos = record.write_videos(video_dir, video_prefix, success_any=rule == "any_step")
    return EvalOutcome(float(success.mean()), float(tally.returns.mean()), rows, time.time() - t0, config.protocol,
                       motion=motion, motion_translation_error=trans, motion_rotation_error_deg=rot, videos=videos)


class _Rollout:
    """The episodes of one evaluation played side by side: a batched policy call per chunk, then
    `n_action_steps` vector-env steps of it (DP3's multistep rollout)."""

    def __init__(self, policy, env, spec: TaskSpec, config: EvalConfig, seeds: list[int], device: torch.device,
                 precision: str, use_pc_color: bool):
        self.policy, self.env, self.spec, self.config, self.seeds = policy, env, spec, config, seeds
        self.device, self.precision, self.use_pc_color = device, precision, use_pc_color
        self.dp3 = config.protocol == "dp3"
        self.max_steps = min(spec.eval_steps, config.max_steps or spec.eval_steps)
        # One noise generator per episode, seeded with its reset seed: an episode's actions do not depend
        # on which other episodes share its batch (so batched and one-by-one evaluation agree).
        self.generator = None if self.dp3 else [torch.Generator(device=device).manual_seed(s) for s in seeds]

    def reset(self) -> dict:
        """Reset every env (seeded, or unseeded under the dp3 protocol); the first observations."""
        env, n = self.env, len(self.seeds)
        if self.dp3 and all(env.call("has_wrapper_attr", "episode_index")):
            # DP3 runs its episodes one after another in one env, and DexArt's env steps through its
            # object instances on each unseeded reset; fresh envs would all start at the first one
            env.set_attr("episode_index", list(range(n)))
        obs, _ = env.reset(seed=None if self.dp3 else self.seeds)
        missing = [k for k in self.policy.obs_keys if k not in obs]
        if missing:
            raise MbabenchError(f"{self.spec.id}: the env observation lacks {', '.join(missing)} which the policy needs")
        return obs

    def run(self, n_video: int, unread: _UnreadFrames) -> tuple[RolloutRecorder, _Episodes]:
        """Play every episode to its end; what was recorded and each episode's tally."""
        from mbabench.motion import motion_lead

        policy, n = self.policy, len(self.seeds)
        obs = self.reset()
        stack = ObservationStack(obs, policy.obs_keys, policy.n_obs_steps)
        # the frames the object head's targets are shifted by (dataset alignment)
        record = RolloutRecorder(n, n_video, C.OBJECT_POSE in obs, policy.n_obs_steps, motion_lead(policy),
                                 self.config.video_size)
        first = record.frames(self.env)
        for i in range(n):
            record.observed(i, obs, first.get(i))
        tally = _Episodes(n, self.dp3, policy.n_obs_steps)
        while tally.active.any():
            self.play_chunk(stack, record, tally, unread)
        return record, tally

    def play_chunk(self, stack: ObservationStack, record: RolloutRecorder, tally: _Episodes, unread: _UnreadFrames) -> None:
        """One policy call for every running episode, and up to `n_action_steps` env steps of its chunk."""
        from mbabench.precision import autocast

        env, n = self.env, len(self.seeds)
        with autocast(self.device, self.precision):
            out = self.policy.predict_action(stack.policy_input(self.device, self.use_pc_color), self.generator)
        chunk = out["action"].detach().cpu().numpy().astype(np.float32)
        want = (n, self.policy.n_action_steps, self.spec.action_dim)
        if chunk.shape != want:  # a plug-in's head that squeezes a batch of one, say: the env would fail obscurely
            raise MbabenchError(f"{self.spec.id}: predict_action's 'action' is {chunk.shape} for {n} episode(s), "
                                f"expected {want}")
        if "object_motion" in out and record.has_pose:  # an MBA policy: keep what its object head predicted
            motion = out["object_motion"].detach().cpu().numpy().astype(np.float64)
            for i in np.flatnonzero(tally.active):
                record.chunk(i, int(tally.steps[i]), motion[i])
        flags: list[list[bool]] = [[] for _ in range(n)]
        for j in range(self.policy.n_action_steps):
            if not tally.active.any():
                break
            unread.before_step(j)
            obs, reward, terminated, truncated, info = env.step(chunk[:, j])
            ok = np.asarray(info.get("success", np.zeros(n, dtype=bool)), dtype=bool).reshape(n)
            frames = record.frames(env, tally.active)
            for i in np.flatnonzero(tally.active):
                tally.steps[i] += 1
                tally.returns[i] += float(reward[i])
                flags[i].append(bool(ok[i]))
                stack.push(i, obs)
                record.observed(i, obs, frames.get(i), bool(ok[i]))
                if terminated[i] or truncated[i] or tally.steps[i] >= self.max_steps:
                    tally.active[i] = False
        tally.end_chunk(flags)


def evaluate_run(folder, episodes: int | None = None, protocol: str | None = None, device: str = "auto",
                 video: bool = False, overrides: dict | None = None) -> EvalOutcome:
    """Evaluate a run folder's latest checkpoint (EMA weights) with its profile's eval settings,
    changed by `overrides` of `eval.*` fields (`--set eval.protocol=dp3`, as `train` and `sweep` take).

    `video`: write every episode to `<run>/videos/eval_episode<kk>.mp4` (replacing an earlier eval's).
    """
    import dataclasses as dc
    from pathlib import Path

    from mbabench.checkpoint import load_ema_policy
    from mbabench.devices import resolve_device
    from mbabench.io import check_writable_dir
    from mbabench.overrides import COUNT
    from mbabench.profiles import override_profile

    folder = Path(folder)
    if episodes is not None and episodes < 1:
        raise MbabenchError(f"episodes must be >= 1, got {episodes}")
    if episodes is not None:
        COUNT.check("--episodes", episodes)  # before the checkpoint is loaded; the seed rule comes with the profile
    others = [k for k in (overrides or {}) if not k.startswith("eval.")]
    if others:
        raise MbabenchError(f"eval --set changes evaluation settings only (eval.*), not {', '.join(others)}")
    if protocol is not None and protocol not in PROTOCOLS:  # before the checkpoint is loaded
        raise MbabenchError(f"--protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    if not (folder / C.RUN_CHECKPOINT).exists():
        raise MbabenchError(f"{folder}: no {C.RUN_CHECKPOINT} (not a run folder, or training has not checkpointed yet)")
    dev = resolve_device(device)
    if video:
        check_writable_dir(folder / C.RUN_VIDEOS)  # before the episodes are run
    policy, _, profile, spec, _ = load_ema_policy(folder, dev)
    if episodes is not None:  # checked as the setting it is (its range, the seed rule)
        overrides = {**(overrides or {}), "eval.episodes": episodes}
    config = override_profile(profile, overrides).eval
    config = config if protocol is None else dc.replace(config, protocol=protocol)
    n = config.episodes if episodes is None else episodes
    from mbabench.precision import resolve_precision

    precision = resolve_precision(profile.training.precision, dev)
    return evaluate(policy, spec, config, episodes=episodes, device=dev, use_pc_color=profile.dp3.use_pc_color,
                    video_episodes=n if video else 0, video_dir=folder / C.RUN_VIDEOS if video else None,
                    video_prefix="eval_", precision=precision)
