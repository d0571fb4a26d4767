"""The DexArt expert: stable-baselines3 PPO on the privileged state, trained per task.

DexArt trains PPO with a small PointNet on the point cloud + imagined hand points + robot state,
10 SubprocVecEnvs, 2000 steps each per iteration, minibatch 500, 10 epochs, lr 1e-4, γ 0.99,
λ 0.95, clip 0.2 (docs/dexart.md#ppo-expert). We keep SB3 and those hyperparameters (profile `paper`, `ppo_config`), with
two changes, both because the expert only has to produce successful demonstrations, not be a
vision policy itself:
* the policy is an MLP on `full_state` (robot state + object pose, joint value, handle point and
  contact flags) instead of the PointNet extractor: the same information the point cloud carries,
  without rendering, so an env step costs ~2 ms instead of ~25 ms on a CPU;
* DexArt's modified SB3 skips minibatches whose approx-KL exceeds a decaying threshold; stock SB3
  has no such rule (its `target_kl` stops the epoch instead), so we train without it.
The `cpu` profile adds a third (`normalize`): SB3's VecNormalize on observations and rewards. DexArt
normalises nothing; but our full_state mixes metres, radians, velocities and 0/1 flags, and the lid
tasks pay a one-step success bonus of (250 − t)·1.2·p ≈ 100–300 against per-step rewards of ~0.1,
which without reward scaling swamps the value function at the first success. The statistics are
saved next to the checkpoint (`ppo_normalize.npz`, plain arrays) and applied when the expert acts.
Checkpoints are ours, not SB3's zip: SB3's `PPO.load` unpickles the zip's `data` entry, so a crafted
file would run code. `ppo_policy.pt` holds the policy's and optimiser's state dicts and the counters
(read with `weights_only=True`), `ppo.json` the settings the model is rebuilt from; an SB3 zip
(`ppo.zip`, what older mbabench versions wrote) is refused by name before anything reads it.
The `cpu` profile also warm-starts PPO from the scripted expert (`ppo_warmstart`: behaviour cloning,
then VecNormalize frozen and a small learning rate), because from scratch it found no success in
300k steps. The demos are still recorded with full observations (point clouds, images) by
`generate-demos`.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import numpy as np

from mbabench import constants as C
from mbabench.checkpoint import truncate_log
from mbabench.errors import MbabenchError
from mbabench.experts.dexart_state import state_env
from mbabench.experts.ppo_config import PROFILES, PPOProfile  # noqa: F401  (PROFILES: looked up here too)
from mbabench.experts.settings import ExpertSettings, record_settings, refuse_other_settings
from mbabench.io import append_parquet, atomic_path, ensure_dir, read_json, read_parquet, torch_load, torch_save, write_json
from mbabench.tasks import TaskSpec

CHECKPOINT = "ppo_policy.pt"  # state dicts + counters, loaded weights-only (module docstring)
META = "ppo.json"  # the settings the model is rebuilt from, and what the run was
LEGACY_CHECKPOINT = "ppo.zip"  # SB3's own format: loading it unpickles, so it is refused, never read
NORMALIZE = "ppo_normalize.npz"  # VecNormalize statistics (profiles with normalize=True)
LOG = "train_log.parquet"
FORMAT = 1  # of CHECKPOINT + META; a META of another format is refused


# ----------------------------------------------------------------------------- env plumbing
def _vec_env(spec: TaskSpec, n_envs: int, seed: int):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    fns = [functools.partial(state_env, spec.id, seed + i) for i in range(n_envs)]
    vec = SubprocVecEnv(fns, start_method="forkserver") if n_envs > 1 else DummyVecEnv(fns)
    return VecMonitor(vec)


# ----------------------------------------------------------------------------- training
def _save_checkpoint(model, path: Path) -> None:
    """Weights, Adam moments and counters as tensors and ints only: loadable with `weights_only=True`."""
    torch_save({"policy": model.policy.state_dict(), "optimizer": model.policy.optimizer.state_dict(),
                "num_timesteps": int(model.num_timesteps), "n_updates": int(model._n_updates)}, path)


def _save_normalize(env, path: Path) -> None:
    """VecNormalize statistics as plain arrays (no pickle), written atomically."""
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, obs_mean=env.obs_rms.mean, obs_var=env.obs_rms.var, obs_count=env.obs_rms.count,
                     ret_mean=env.ret_rms.mean, ret_var=env.ret_rms.var, ret_count=env.ret_rms.count,
                     clip_obs=env.clip_obs, epsilon=env.epsilon)


def _load_normalize(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, KeyError) as e:
        raise MbabenchError(f"{path}: not a readable VecNormalize statistics file ({type(e).__name__})") from None


def _restore_normalize(env, stats: dict) -> None:
    env.obs_rms.mean, env.obs_rms.var, env.obs_rms.count = stats["obs_mean"], stats["obs_var"], float(stats["obs_count"])
    env.ret_rms.mean, env.ret_rms.var, env.ret_rms.count = stats["ret_mean"], stats["ret_var"], float(stats["ret_count"])


def _checkpoint(model, env, out: Path, spec: TaskSpec, prof: PPOProfile, warm_start: dict | None = None) -> None:
    """The metadata, the normalisation statistics (if any), then the checkpoint: each file is atomic and the
    checkpoint comes last, so a kill anywhere leaves a checkpoint whose metadata is already on disk (what
    the metadata holds is fixed for the run; its `timesteps` is for people, the checkpoint's counters rule)."""
    from stable_baselines3.common.vec_env import VecNormalize

    if warm_start is None and (out / META).exists():  # keep the warm-start record across checkpoints
        warm_start = read_json(out / META).get("warm_start")
    space = model.action_space
    write_json(out / META, {"format": FORMAT, "task": spec.id, "timesteps": int(model.num_timesteps),
                            "suite_version": C.SUITE_VERSION["dexart"], "profile": dataclasses.asdict(prof),
                            "normalize": isinstance(env, VecNormalize), "warm_start": warm_start,
                            "observation_dim": int(model.observation_space.shape[0]),
                            "action_low": space.low.tolist(), "action_high": space.high.tolist()})
    if isinstance(env, VecNormalize):
        _save_normalize(env, out / NORMALIZE)
    _save_checkpoint(model, out / CHECKPOINT)


def _callback(out: Path, spec: TaskSpec, prof: PPOProfile, total: int, console=None):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    from stable_baselines3.common.callbacks import BaseCallback

    class Progressive(BaseCallback):
        """Rich progress, a Parquet row per PPO iteration (return, success), atomic checkpoints."""

        def __init__(self):
            super().__init__()
            self.returns, self.successes, self.iteration = [], [], 0
            self.any_success = None
            self.t0 = time.time()
            self.progress = Progress(TextColumn(f"PPO {spec.id}"), BarColumn(), MofNCompleteColumn(),
                                     TextColumn("{task.fields[stats]}"), TimeRemainingColumn(), console=console)
            self.bar = None

        def _on_training_start(self):
            self.progress.start()
            self.bar = self.progress.add_task("train", total=total, completed=self.num_timesteps, stats="")
            self.any_success = np.zeros(self.training_env.num_envs, dtype=bool)
            self.steps_at_start = self.num_timesteps

        def _on_step(self) -> bool:
            for i, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"])):
                self.any_success[i] |= bool(info.get("success", False))
                if done:
                    # DexArt's success: is_eval_done at any step of the episode (docs/dexart.md#ppo-evaluation).
                    self.returns.append(float(info["episode"]["r"]))
                    self.successes.append(bool(self.any_success[i]))
                    self.any_success[i] = False
            self.progress.update(self.bar, completed=self.num_timesteps)
            return True

        def _on_rollout_end(self):
            self.iteration = int(self.num_timesteps) // (prof.n_steps * prof.n_envs)
            elapsed = time.time() - self.t0
            row = {"timesteps": int(self.num_timesteps), "iteration": self.iteration, "episodes": len(self.returns),
                   "mean_return": float(np.mean(self.returns)) if self.returns else float("nan"),
                   "success_rate": float(np.mean(self.successes)) if self.successes else float("nan"),
                   "fps": (self.num_timesteps - self.steps_at_start) / max(elapsed, 1e-6), "wall_s": elapsed}
            append_parquet(out / LOG, [row])
            self.progress.update(self.bar, stats=f"return {row['mean_return']:.2f}  success {row['success_rate']:.2f}")
            self.returns, self.successes = [], []
            if self.iteration % prof.checkpoint_every == 0:
                _checkpoint(self.model, self.model.get_env(), out, spec, prof)

        def _on_training_end(self):
            self.progress.stop()

    return Progressive()


def train(spec: TaskSpec, out: Path, settings: ExpertSettings, device: str = "auto", resume: bool = True, seed: int = 0,
          console=None) -> Path:
    """Train (or continue) the PPO expert of a DexArt task with `settings` (`mbabench.experts.settings`:
    a profile with `--set ppo.*` over it); returns `<out>/ppo_policy.pt`."""
    import torch

    from mbabench.devices import resolve_device

    if spec.suite != "dexart":
        raise MbabenchError(f"{spec.id}: the PPO expert is for DexArt tasks")
    prof, total = settings.config, settings.config.total_timesteps
    torch_device = resolve_device(device, auto="cpu")  # before anything on disk is touched
    out = ensure_dir(out)
    ckpt = out / CHECKPOINT
    state, meta = _resume_state(out, spec, settings) if resume else (None, None)
    if state is not None:
        if state["num_timesteps"] >= total:
            return ckpt
        truncate_log(out / LOG, "timesteps", last=state["num_timesteps"])  # rows logged after it are redone
    torch.set_num_threads(prof.torch_threads)
    env = _vec_env(spec, prof.n_envs, seed)
    if prof.normalize:
        from stable_baselines3.common.vec_env import VecNormalize

        env = VecNormalize(env, norm_obs=True, norm_reward=True, gamma=prof.gamma)
        if state is not None and (out / NORMALIZE).exists():
            _restore_normalize(env, _load_normalize(out / NORMALIZE))
            if meta.get("warm_start"):
                env.training = False  # statistics stay those the warm start fitted (see _warm_start)
    try:
        model = _new_model(env, prof, seed, torch_device)
        if state is not None:
            _restore_model(model, state, ckpt)
        else:
            for name in (CHECKPOINT, LEGACY_CHECKPOINT, META, LOG, NORMALIZE):  # --no-resume: start over
                (out / name).unlink(missing_ok=True)
        record_settings(out, spec, settings)
        if state is None and prof.warm_start_episodes > 0:
            _warm_start(model, env, spec, prof, seed, out, console)
        model.learn(total_timesteps=total - int(model.num_timesteps), callback=_callback(out, spec, prof, total, console),
                    reset_num_timesteps=False)
        _checkpoint(model, env, out, spec, prof)
    finally:
        env.close()
    return ckpt


def _new_model(env, prof: PPOProfile, seed: int, device):
    """SB3's PPO as the profile says; a resume loads its state dicts into this same build."""
    import torch
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", env, learning_rate=prof.learning_rate, n_steps=prof.n_steps, batch_size=prof.batch_size,
               n_epochs=prof.n_epochs, gamma=prof.gamma, gae_lambda=prof.gae_lambda, clip_range=prof.clip_range,
               ent_coef=prof.ent_coef, vf_coef=prof.vf_coef, max_grad_norm=prof.max_grad_norm, seed=seed,
               policy_kwargs={"net_arch": {"pi": list(prof.net_arch), "vf": list(prof.net_arch)},
                              "activation_fn": torch.nn.ReLU},
               device=device, verbose=0)


def _resume_state(out: Path, spec: TaskSpec, settings: ExpertSettings) -> tuple[dict | None, dict | None]:
    """(checkpoint, metadata) to continue from, or (None, None) for a fresh start. Checked before any
    env is built: an SB3 zip, another task or suite version, or other settings are one-line errors."""
    ckpt = out / CHECKPOINT
    if not ckpt.exists():
        if (out / LEGACY_CHECKPOINT).exists():
            raise MbabenchError(_legacy_message(out / LEGACY_CHECKPOINT, spec))
        return None, None
    meta = _read_meta(ckpt, spec)
    refuse_other_settings(ckpt, meta.get("profile") or {}, settings)
    state = torch_load(ckpt)
    if not isinstance(state, dict) or not {"policy", "optimizer", "num_timesteps", "n_updates"} <= set(state):
        raise MbabenchError(f"{ckpt}: not a mbabench PPO checkpoint (lacks policy, optimizer or counters)")
    return state, meta


def _restore_model(model, state: dict, path: Path) -> None:
    try:
        model.policy.load_state_dict(state["policy"])
        model.policy.optimizer.load_state_dict(state["optimizer"])
    except (KeyError, RuntimeError, ValueError, TypeError) as e:
        raise MbabenchError(f"{path}: its weights do not fit the PPO model ({type(e).__name__}); "
                            "--no-resume --overwrite starts over") from None
    model.num_timesteps, model._n_updates = int(state["num_timesteps"]), int(state["n_updates"])


def _legacy_message(path: Path, spec: TaskSpec) -> str:
    return (f"{path}: an SB3 zip checkpoint, which mbabench no longer reads (loading one unpickles its contents, "
            f"which can run code); retrain it with `mbabench train-expert --task {spec.id} --no-resume`")


def _read_meta(ckpt: Path, spec: TaskSpec) -> dict:
    """The checkpoint's `ppo.json`: required (the model is rebuilt from it) and of this format, task and suite version."""
    path = ckpt.with_name(META)
    if not path.is_file():
        raise MbabenchError(f"{ckpt}: {path.name} is missing beside it (the settings the model is rebuilt from)")
    meta = read_json(path)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise MbabenchError(f"{path}: not a mbabench PPO checkpoint's metadata of format {FORMAT}")
    if meta.get("task") != spec.id:
        raise MbabenchError(f"{ckpt} is a PPO checkpoint of {meta.get('task')}, not {spec.id}")
    if meta.get("suite_version") != C.SUITE_VERSION["dexart"]:
        raise MbabenchError(f"{ckpt}: trained on DexArt suite version {meta.get('suite_version')}, this is "
                            f"version {C.SUITE_VERSION['dexart']}; retrain with `mbabench train-expert --task {spec.id}`")
    return meta


def _warm_start(model, env, spec: TaskSpec, prof: PPOProfile, seed: int, out: Path, console=None) -> None:
    """Clone the scripted expert into the fresh model (and VecNormalize), then checkpoint it."""
    from stable_baselines3.common.vec_env import VecNormalize

    from mbabench.experts import ppo_warmstart

    t0 = time.time()
    data = ppo_warmstart.collect(spec, prof.warm_start_episodes, seed)
    venv = env if isinstance(env, VecNormalize) else None
    if venv is not None:
        ppo_warmstart.fit_normalizer(venv, data, prof.gamma)
        # Freeze them: the cloned actor only works on inputs normalised as it was trained, and PPO's
        # first rollouts (a few thousand steps) would otherwise move the running mean and variance.
        venv.training = False
    stats = ppo_warmstart.clone(model, data, venv, epochs=prof.warm_start_epochs, log_std=prof.warm_start_log_std, seed=seed)
    if prof.warm_start_dagger_rounds > 0:
        stats["dagger"] = ppo_warmstart.relabel(model, data, spec, venv, rounds=prof.warm_start_dagger_rounds,
                                                episodes=prof.warm_start_dagger_episodes,
                                                log_std=prof.warm_start_log_std, seed=seed)
    stats["wall_s"] = time.time() - t0
    if console is not None:
        console.print(f"{spec.id}: warm start from {stats['episodes']} scripted episodes ({stats['attempts']} tried, "
                      f"{stats['samples']} steps): action MSE {stats['action_mse']:.4f}, {stats['wall_s']:.0f} s")
    _checkpoint(model, env, out, spec, prof, warm_start=stats)


# ----------------------------------------------------------------------------- loading
def find_checkpoint(spec: TaskSpec, checkpoint: Path | None) -> Path:
    """`--expert` resolved to a `ppo_policy.pt`; an SB3 zip, or a file of any other name, is refused unread."""
    from mbabench.experts import find_checkpoint as find

    if checkpoint is not None and checkpoint.is_file() and checkpoint.name != CHECKPOINT:
        if checkpoint.name == LEGACY_CHECKPOINT or checkpoint.suffix == ".zip":
            raise MbabenchError(_legacy_message(checkpoint, spec))
        raise MbabenchError(f"{checkpoint}: not a mbabench PPO checkpoint (expected {CHECKPOINT} beside {META}, "
                            "or their folder)")
    has_checkpoint(spec, checkpoint)  # an SB3 zip where the checkpoint should be is refused by name
    return find(spec, checkpoint, CHECKPOINT, "PPO")


def has_checkpoint(spec: TaskSpec, checkpoint: Path | None) -> bool:
    """Whether `--expert` (None, a file, a task folder, the experts root) holds a PPO checkpoint; one that
    holds only an SB3 zip is an error, not a missing checkpoint (generate-demos' `auto` must not fall
    back to the scripted expert silently)."""
    from mbabench.experts import find_checkpoint as find

    for name in (CHECKPOINT, LEGACY_CHECKPOINT):
        try:
            found = find(spec, checkpoint, name, "PPO")
        except MbabenchError:
            continue
        if found.name == LEGACY_CHECKPOINT:
            raise MbabenchError(_legacy_message(found, spec))
        return True
    return False


class PPOExpert:
    """Deterministic PPO actions (the Gaussian mean, as DP3's demo script uses) from `full_state`."""

    # Acts on full_state only, so demo generation probes episodes without cameras and renders just
    # the kept ones (the physics does not depend on rendering; tests/suites/test_dexart.py checks it).
    needs_render = False

    def __init__(self, model, spec: TaskSpec, normalize: dict | None = None):
        self.model, self.spec, self.normalize = model, spec, normalize
        want = model.observation_space.shape
        self.state_dim = want[0] if want else None

    def reset(self) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        state = np.asarray(obs[C.FULL_STATE], dtype=np.float32)
        if state.shape != (self.state_dim,):
            raise MbabenchError(f"{self.spec.id}: the PPO expert expects a {self.state_dim}-d full_state, got {state.shape} "
                                "(was it trained with another suite version?)")
        if self.normalize is not None:  # VecNormalize.normalize_obs, from the saved statistics
            n = self.normalize
            state = np.clip((state - n["obs_mean"]) / np.sqrt(n["obs_var"] + n["epsilon"]), -n["clip_obs"], n["clip_obs"])
            state = state.astype(np.float32)
        action, _ = self.model.predict(state, deterministic=True)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


def load_expert(spec: TaskSpec, checkpoint: Path | None = None) -> PPOExpert:
    path = find_checkpoint(spec, checkpoint)
    meta = _read_meta(path, spec)
    normalize = None
    if meta.get("normalize"):
        if not path.with_name(NORMALIZE).exists():
            raise MbabenchError(f"{path}: trained with VecNormalize but {path.with_name(NORMALIZE)} is missing")
        normalize = _load_normalize(path.with_name(NORMALIZE))
    policy = _policy(meta, path.with_name(META))
    state = torch_load(path)
    try:
        policy.load_state_dict(state["policy"])
    except (KeyError, RuntimeError, ValueError, TypeError) as e:
        raise MbabenchError(f"{path}: its weights do not fit the policy {META} describes ({type(e).__name__})") from None
    policy.set_training_mode(False)
    return PPOExpert(policy, spec, normalize)


def _policy(meta: dict, meta_path: Path):
    """SB3's MlpPolicy as PPO builds it, from the spaces and network sizes the metadata records."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    try:
        net = [int(n) for n in meta["profile"]["net_arch"]]
        observation = spaces.Box(-np.inf, np.inf, (int(meta["observation_dim"]),), np.float32)
        action = spaces.Box(np.asarray(meta["action_low"], np.float32), np.asarray(meta["action_high"], np.float32))
    except (KeyError, TypeError, ValueError) as e:
        raise MbabenchError(f"{meta_path}: a missing or malformed field ({type(e).__name__}: {e})") from None
    return ActorCriticPolicy(observation, action, lambda _: 0.0, net_arch={"pi": net, "vf": net},
                             activation_fn=torch.nn.ReLU)


def training_log(folder: Path | str):
    """The Parquet log of a PPO run (timesteps, mean_return, success_rate per iteration)."""
    path = Path(folder) / LOG
    if not path.exists():
        raise MbabenchError(f"no PPO training log at {path}")
    return read_parquet(path)
