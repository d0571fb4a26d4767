"""One training loop for all four policies: DP3's protocol (docs/protocol.md#optimiser-and-schedule), resumable.

`train_run` builds the policy from a profile, fits its normalizer on the demo store, trains with
AdamW + diffusers' cosine schedule (warmup) + an EMA of the weights, evaluates the EMA policy at
the end of every epoch with `epoch % rollout_every == 0` (DP3: 0, 200, ..., 2800), logs every epoch
and evaluation to the run folder's Parquet files, and writes `result.json` only when done.

Checkpoints hold state dicts only (model, EMA, optimizer, LR scheduler, the torch / numpy / python
/ dataloader RNG states) and are written atomically after every evaluation, every
`checkpoint_every` epochs, at the end and when a sweep worker is asked to stop (mbabench.preemption); a resumed run continues at the next epoch and produces
exactly the losses the uninterrupted run would have.

`train_run` reads as its stages: the inputs checked (`_check_inputs`), the stored settings of a run it
would resume (`_keep_stored_settings`), the training state built in DP3's order (`_Training`), restored
from the checkpoint, the logs cut back to it (`_start_logs`), the epochs (`_epochs`, `_evaluate_epoch`)
and the result (`_write_result`). The order of the RNG draws is the one every run's scores depend on.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from mbabench import constants as C
from mbabench import preemption, results, run_discard
from mbabench.checkpoint import make_ema, rng_state, seed_everything, set_rng_state, truncate_log
from mbabench.devices import hardware_label, resolve_device
from mbabench.demos.dataset import MOTION_LEAD, DemoDataset
from mbabench.demos.store import store_path
from mbabench.environment import environment
from mbabench.errors import MbabenchError, RunFailed
from mbabench.io import check_writable_dir, read_json, remove_cut_writes, torch_load, torch_save, write_json
from mbabench.memory import release_freed_memory
from mbabench.policies import PolicySpec, build_task_policy, resolve_policy, uses_object_motion
from mbabench.policies.encoders import compile_hot_path, set_fast_path
from mbabench.precision import autocast, resolve_precision
from mbabench.profiles import Profile, profile_to_dict, stored_profile_differences, task_profile
from mbabench.run_lock import one_trainer
from mbabench.tasks import TaskSpec, get_task
from mbabench.tracking import TENSORBOARD_DIR, WANDB_DIR


def make_dataset(policy_id: str, spec: TaskSpec, profile: Profile, demos: Path, policy, demo_seed: int = 0) -> DemoDataset:
    path = store_path(demos, spec.id, demo_seed)
    if not path.exists():
        raise MbabenchError(f"no demos for {spec.id} at {path}; generate them with "
                            f"`mbabench generate-demos --tasks {spec.id} --out {demos}"
                            + (f" --seed {demo_seed}`" if demo_seed else "`"))
    dataset = DemoDataset(path, obs_keys=policy.obs_keys, horizon=policy.horizon, n_obs_steps=policy.n_obs_steps,
                          n_action_steps=policy.n_action_steps, split="train", max_train_episodes=profile.training.max_train_episodes,
                          with_object_motion=uses_object_motion(policy_id), use_pc_color=profile.dp3.use_pc_color,
                          motion_lead=MOTION_LEAD[profile.mba.motion_window],
                          action_bounds=C.ACTION_BOUNDS if profile.training.clip_actions else None)
    made_with = dataset.store.attrs.get("seed")  # generated stores record it; DP3's and synthetic ones do not
    if made_with is not None and int(made_with) != demo_seed:
        raise MbabenchError(f"{path} holds the demos of seed {made_with}, not demo set {demo_seed}: a run's demo seed "
                            "must name the demos it trained on (regenerate the store with --force)")
    held = dataset.store.attrs.get("task", spec.id)  # DP3's own stores do not say
    if held != spec.id:
        raise MbabenchError(f"{path} holds demos of {held}, not {spec.id}")
    return dataset


@torch.no_grad()
def open_loop_action_mse(policy, dataset: DemoDataset, device: torch.device, max_windows: int = 64, seed: int = 0) -> float:
    """MSE (env units) between the actions the policy samples and the demo's, over the whole horizon,
    on up to `max_windows` evenly spaced windows of `dataset` (the held-out episode).

    Diffusion Policy logs the same quantity on a training batch (`train_action_mse_error`); on the
    held-out episode it tells a learning policy from a broken one long before rollouts succeed, at
    the cost of one batched sampling call. NaN if the dataset has no windows.
    """
    if len(dataset) == 0:
        return float("nan")
    idx = np.unique(np.linspace(0, len(dataset) - 1, min(max_windows, len(dataset))).round().astype(int))
    batch = {k: v.to(device) for k, v in dataset.__getitems__(idx).items()}
    gen = torch.Generator(device=device).manual_seed(seed)
    pred = policy.predict_action(batch, generator=gen)["action_pred"]
    return float(torch.mean((pred - batch[C.ACTION]) ** 2))


def _save_checkpoint(path: Path, state: dict) -> None:
    torch_save(state, path)  # one seam, so the tests can crash a run between two checkpoints
    run_discard.complete(path.parent)  # the new run trains: what --no-resume set aside can go


# The files of a run folder that only its trainer writes (eval --run writes only videos/).
TRAINER_FILES = (C.RUN_CONFIG, C.RUN_CHECKPOINT, C.RUN_TRAIN_LOG, C.RUN_EVALS, C.RUN_EPISODES, C.RUN_MOTION, C.RUN_RESULT)
# What `--no-resume` discards: the run's files, its videos and its tracker logs.
DISCARDED_BY_NO_RESUME = (*TRAINER_FILES, C.RUN_VIDEOS, TENSORBOARD_DIR, WANDB_DIR)


def train_run(task: str, policy: str, seed: int, profile: str = "smoke", out: Path = Path("runs"), demos: Path = Path("data"),
              overrides: dict | None = None, resume: bool = True, device: str = "auto", progress: bool = True,
              logger: str = "none", demo_seed: int = 0, overwrite: bool = False) -> Path:
    """Train (or resume, or return if already done) one run; returns its folder.

    `demo_seed` picks the demo set (the store `generate-demos --seed demo_seed` writes): a second axis of
    replication next to the training `seed`, recorded in config.json and result.json.

    `resume=False` discards an unfinished run's progress; a finished run (result.json) is discarded
    only with `overwrite` as well, and only once the new run's settings, demos and device are known good;
    the discarded files are kept aside until the new run's first checkpoint (`mbabench.run_discard`).
    `logger` (none, tensorboard, wandb) mirrors the Parquet logs and the rollout videos to an
    experiment tracker in the run folder (`mbabench.tracking`).
    """
    inputs = (task, policy, seed, profile, out, overrides, resume, device, logger, demo_seed, overwrite)
    run = _check_inputs(*inputs)
    with one_trainer(run.folder):  # from here on the folder is read and written: by this process only
        remove_cut_writes(run.folder, TRAINER_FILES)  # what a killed sitting's last atomic write left
        _put_back_a_discard(run.folder, "a --no-resume was stopped before the new run's first checkpoint")
        run = _check_inputs(*inputs)  # again, under the lock: the folder may have changed since (done, put back)
        try:
            _train(run, Path(demos), resume, logger, progress)
        except BaseException as e:
            _put_back_a_discard(run.folder, "the new run stopped before its first checkpoint")
            if isinstance(e, Exception) and not isinstance(e, MbabenchError):
                _add_note(e, _failure_note(run))
            raise
    return run.folder


def _failure_note(run: "_Run") -> str:
    """Which run an unexpected exception ended, and whose code: in a sweep's worker.log, or a plug-in's
    traceback, the last line otherwise names neither."""
    spec = run.policy_spec
    version = f" {spec.version}" if spec.version not in ("", "unknown") else " (version unknown)"
    source = "built-in" if spec.builtin else f"plug-in {spec.reference} from {spec.package}{version}"
    kept = "the folder keeps its last checkpoint" if run.checkpoint.exists() else "no checkpoint was written yet"
    return f"{C.FAILURE_NOTE}{run.folder} failed (policy {spec.name}: {source}); {kept}"


def _add_note(error: Exception, note: str) -> None:
    """The note under the traceback's last line (Python 3.11+); on 3.10, which prints no notes, on stderr now."""
    if hasattr(error, "add_note"):
        error.add_note(note)
    else:
        print(note, file=sys.stderr, flush=True)


def _train(run: "_Run", demos: Path, resume: bool, logger: str, progress: bool) -> None:
    config = _run_config(run)
    if resume and (run.done or run.checkpoint.exists()):
        _keep_stored_settings(run, config)
        if run.done:  # a sweep asks this of every run; a person should know nothing was trained
            print(f"notice: {run.folder} is finished; nothing trained (--no-resume --overwrite trains it again)",
                  file=sys.stderr, flush=True)
            return
    training = _Training(run, demos, resume)
    if resume and run.checkpoint.exists():
        training.restore(run.checkpoint)
    _start_logs(run, training, config)
    _epochs(run, training, config, logger, progress)
    _write_result(run, training)


def _put_back_a_discard(folder: Path, why: str) -> None:
    if run_discard.recover(folder, DISCARDED_BY_NO_RESUME):
        print(f"notice: {folder}: put back the run that --no-resume had set aside ({why})", file=sys.stderr, flush=True)


@dataclasses.dataclass(frozen=True)
class _Run:
    """What names a run and where it lives, once the inputs are checked: every stage reads it."""

    spec: TaskSpec
    policy_spec: PolicySpec  # a built-in policy or a plug-in
    profile_name: str
    prof: Profile
    seed: int
    demo_seed: int
    dev: torch.device
    folder: Path
    done: bool  # the folder holds a finished run (result.json)

    @property
    def policy(self) -> str:
        return self.policy_spec.name

    @property
    def checkpoint(self) -> Path:
        return self.folder / C.RUN_CHECKPOINT


def _check_inputs(task, policy, seed, profile, out, overrides, resume, device, logger, demo_seed, overwrite) -> _Run:
    """Every refusal that needs no model or demos, in the order a user meets them, before anything
    is written: a bad seed, profile, device or logger, and a finished run `--no-resume` would discard."""
    from mbabench.tracking import check_logger

    spec = get_task(task)
    policy_spec = resolve_policy(policy)  # a name, or package.module:NAME of a plug-in
    if not 0 <= seed <= C.MAX_SEED:
        raise MbabenchError(f"--seed must be between 0 and {C.MAX_SEED}, got {seed}")
    if not 0 <= demo_seed <= C.MAX_DEMO_SEED:
        raise MbabenchError(f"--demo-seed must be between 0 and {C.MAX_DEMO_SEED}, got {demo_seed}")
    prof = task_profile(spec, profile, overrides)
    dev = resolve_device(device)
    check_logger(logger)
    folder = results.run_dir(out, spec.id, policy_spec.name, profile, seed, demo_seed)
    if overwrite and resume:
        raise MbabenchError("--overwrite discards a finished run to train it again: give it with --no-resume")
    done = results.is_done(folder)
    if done and not resume and not overwrite:
        raise MbabenchError(f"{folder} holds a finished run ({C.RUN_RESULT}); --no-resume keeps it: add --overwrite "
                            "to discard it and train again, or give another --out")
    check_writable_dir(folder)
    return _Run(spec, policy_spec, profile, prof, seed, demo_seed, dev, folder, done)


def _run_config(run: _Run) -> dict:
    """config.json of this sitting: what the run is, the code and suite it runs on, where it runs."""
    config = {"task": run.spec.id, "policy": run.policy, "seed": run.seed, "demo_seed": run.demo_seed,
              "profile": profile_to_dict(run.prof), "code_version": results.code_version(),
              "suite_version": C.SUITE_VERSION[run.spec.suite],
              "environments": [environment()]}  # one per sitting, never compared on resume (mbabench.environment)
    if not run.policy_spec.builtin:  # which package (and version) made the policy; not compared on resume
        config[C.RUN_PLUGIN] = run.policy_spec.origin()
    return config


def _keep_stored_settings(run: _Run, config: dict) -> None:
    """Refuse to reuse or extend a finished or checkpointed run made with other settings; carry the
    code version, plug-in and earlier sittings the run started with into this sitting's `config`.

    The folder is named by task, policy, profile, seed and demo set only, so other --set values must not land in
    it. Without a checkpoint a run restarts at epoch 0 (its log rows are dropped), so a config.json left
    by a run that died or was refused before checkpointing never blocks a new configuration.
    """
    differences = stored_profile_differences(run.folder, run.prof)
    if differences:
        shown = "; ".join(differences[:3]) + (f"; and {len(differences) - 3} more" if len(differences) > 3 else "")
        raise MbabenchError(f"{run.folder}: the {'finished' if run.done else 'existing'} run used other settings ({shown}): "
                            "give another --out for these settings, or pass --no-resume to train this run over")
    if run.done or not (run.folder / C.RUN_CONFIG).exists():
        return
    started = read_json(run.folder / C.RUN_CONFIG)  # config.json keeps the code (and plug-in) the run started with
    config["code_version"] = started.get("code_version", config["code_version"])
    config["environments"] = [*started.get("environments", []), *config["environments"]]
    if C.RUN_PLUGIN in started:
        config[C.RUN_PLUGIN] = started[C.RUN_PLUGIN]


class _Training:
    """One run's training state: the policy, its EMA, the optimizer, LR schedule and data order, and
    the counters a checkpoint carries (next epoch, step, wall time, every sitting's hardware).

    Built in DP3's order from `seed_everything` on: the RNG draws of building the policy, fitting the
    normalizer and shuffling are what make a run's losses and scores reproducible.
    """

    def __init__(self, run: _Run, demos: Path, resume: bool):
        spec, prof, dev = run.spec, run.prof, run.dev
        seed_everything(run.seed)
        self.model = model = build_task_policy(run.policy, spec, prof)
        dataset = make_dataset(run.policy, spec, prof, demos, model, run.demo_seed)
        if not resume:  # start over: the user asked to discard this run's progress (once its inputs are known good)
            run_discard.set_aside(run.folder, DISCARDED_BY_NO_RESUME)  # gone at the new run's first checkpoint
        model.fit_normalizer(dataset.fit_arrays())
        self.val_dataset = dataset.split_view("val")
        model.to(dev)
        t = prof.training
        self.precision = resolve_precision(t.precision, dev)
        set_fast_path(model, t.fast_path)
        if t.compile:
            compile_hot_path(model)  # copied into eval_policy (_start_logs)
        self.loader_gen = torch.Generator().manual_seed(run.seed)
        self.loader = _loader(dataset, t, dev, self.loader_gen)
        # foreach: one multi-tensor update instead of a Python loop over ~100 parameters (CPU's default);
        # bitwise the same parameters here, ~10% of the optimizer step (`fused` was 3x faster but not exact)
        self.optimizer = torch.optim.AdamW(model.parameters(), lr=t.lr, betas=t.betas, eps=t.eps,
                                           weight_decay=t.weight_decay, foreach=True)
        from diffusers.optimization import get_scheduler

        n = len(self.loader)
        self.steps_per_epoch = n if t.max_steps_per_epoch is None else min(n, t.max_steps_per_epoch)
        self.lr_scheduler = get_scheduler("cosine", self.optimizer, num_warmup_steps=t.lr_warmup_steps,
                                          num_training_steps=self.steps_per_epoch * t.num_epochs)
        self.ema = make_ema(model, prof)
        self.ema.to(dev)
        self.dev = dev
        self.start_epoch, self.step, self.wall = 0, 0, 0.0
        self.hardware = [hardware_label(dev)]  # every sitting's, in order: `wall` sums over them
        self.evals_so_far: list[float] = []
        self.eval_policy = None  # the EMA weights' copy the evaluations run (_start_logs)

    def restore(self, path: Path) -> None:
        """Continue where the checkpoint left off: weights, EMA, optimizer, schedule, every RNG, counters.

        Loaded on the CPU: the RNG states must come back as CPU tensors (a GPU-mapped checkpoint made
        every resume on a GPU fail); load_state_dict copies the weights and optimizer state to the device.
        """
        ckpt = torch_load(path, map_location="cpu")
        self.model.load_state_dict(ckpt["model"])
        self.ema.load_state_dict(ckpt["ema"])
        self.ema.to(self.dev)
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.lr_scheduler.load_state_dict(ckpt["lr_scheduler"])
        set_rng_state(ckpt["rng"], loader=self.loader_gen)
        self.start_epoch, self.step, self.wall = int(ckpt["epoch"]), int(ckpt["step"]), float(ckpt["wall_time_s"])
        self.hardware = [*ckpt.get("hardware", [results.HARDWARE_NOT_RECORDED]), *self.hardware]  # older checkpoints kept none

    def checkpoint(self, path: Path, next_epoch: int) -> None:
        """Everything `restore` reads, written atomically."""
        _save_checkpoint(path, {
            "model": self.model.state_dict(), "ema": self.ema.state_dict(), "optimizer": self.optimizer.state_dict(),
            "lr_scheduler": self.lr_scheduler.state_dict(), "rng": rng_state(loader=self.loader_gen),
            "epoch": next_epoch, "step": self.step, "wall_time_s": self.wall, "hardware": self.hardware})

    def train_epoch(self, bar, bar_task) -> tuple[dict, float]:
        """One pass over (at most `steps_per_epoch` batches of) the shuffled demos: the mean losses and
        the epoch's wall time. The per-step losses are summed in float64 on the training device and read
        once per epoch: reading them every step would make the host wait for the GPU at every step. The
        sums are the float64 sums of the same float32 values in the same order as on the host."""
        t0 = time.time()
        model, dev = self.model, self.dev
        model.train()
        sums = {k: torch.zeros((), dtype=torch.float64, device=dev) for k in ("loss", "loss_action", "loss_object")}
        absent: set[str] = set()  # a loss the policy does not report (loss_object without MBA): NaN
        n_batches = 0
        for batch in self.loader:
            if n_batches == self.steps_per_epoch:
                break
            batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
            with autocast(dev, self.precision):
                losses = model.compute_loss(batch)
            losses["loss"].backward()
            self.optimizer.step()
            self.optimizer.zero_grad(set_to_none=True)
            self.lr_scheduler.step()
            self.ema.step(model.parameters())
            self.step += 1
            n_batches += 1
            for k in sums:
                if k in losses:
                    sums[k] += losses[k].detach().reshape(()).to(torch.float64)  # a (1,) loss too
                else:
                    absent.add(k)
        means = {k: float("nan") if k in absent else float(v) / max(n_batches, 1) for k, v in sums.items()}
        bar.update(bar_task, loss=means["loss"])
        epoch_time = time.time() - t0
        self.wall += epoch_time
        return means, epoch_time


def _loader(dataset: DemoDataset, t, dev: torch.device, generator: torch.Generator):
    """The shuffled demo windows, one gather per key and batch (`DemoDataset.__getitems__`, not
    batch_size `__getitem__` calls and a collate); the same order as a RandomSampler on `generator`."""
    if dev.type == "cuda" and t.num_workers == 0:
        dataset.to(dev)  # demo stores are MBs to a few GBs: gather the batches on the GPU
    return torch.utils.data.DataLoader(dataset, batch_size=t.batch_size, shuffle=True, generator=generator,
                                       num_workers=t.num_workers, collate_fn=DemoDataset.collate,
                                       pin_memory=dev.type == "cuda" and dataset.device.type == "cpu",
                                       persistent_workers=t.num_workers > 0)


def _start_logs(run: _Run, training: _Training, config: dict) -> None:
    """Drop the log rows written after the checkpoint resumed from (the epochs this sitting trains
    again), write config.json, and make the copy of the policy that the evaluations load the EMA into.

    With no checkpoint every row goes: a run killed during its epoch-0 evaluation has logged epoch 0
    and restarts at 0.
    """
    for name in (C.RUN_TRAIN_LOG, C.RUN_EVALS, C.RUN_EPISODES, C.RUN_MOTION):
        truncate_log(run.folder / name, "epoch", last=training.start_epoch - 1)
    training.evals_so_far = [float(r) for r in results.read_table(run.folder, C.RUN_EVALS)["success_rate"]]
    n_parameters = sum(p.numel() for p in training.model.parameters())
    write_json(run.folder / C.RUN_CONFIG, config | {"num_parameters": n_parameters})
    training.eval_policy = copy.deepcopy(training.model).eval()


def _epochs(run: _Run, training: _Training, config: dict, logger: str, progress: bool) -> None:
    """Train from the next epoch to the last: log each epoch, evaluate every `rollout_every`-th,
    checkpoint after each evaluation, every `checkpoint_every` epochs, at the end and when asked to stop."""
    from mbabench.evaluate import EvalEnvs
    from mbabench.tracking import make_tracker

    t, spec = run.prof.training, run.spec
    label = f"{spec.id} {run.policy} s{run.seed}"
    bar = _progress(progress)
    tracker = make_tracker(logger, run.folder, str(results.RunKey(spec.id, run.policy, run.profile_name, run.seed,
                                                                  run.demo_seed)), config)
    with bar, tracker, EvalEnvs(spec, run.prof.eval) as envs:
        bar_task = bar.add_task(label, total=t.num_epochs, completed=training.start_epoch, loss=float("nan"))
        for epoch in range(training.start_epoch, t.num_epochs):
            means, epoch_time = training.train_epoch(bar, bar_task)
            if not math.isfinite(means["loss"]):
                raise RunFailed(f"{run.folder}: the training loss became {means['loss']} in epoch {epoch} "
                                f"(step {training.step}); the run is stopped (no result written): lower training.lr "
                                "or check the demos")
            train_row = {"epoch": epoch, "step": training.step, **means, "lr": training.lr_scheduler.get_last_lr()[0],
                         "epoch_time_s": epoch_time, "wall_time_s": training.wall}
            results.append_train_log(run.folder, [train_row])
            tracker.log_scalars("train", train_row, training.step)
            evaluated = epoch % run.prof.eval.rollout_every == 0
            if evaluated:
                _evaluate_epoch(run, training, epoch, envs, tracker)
            if evaluated or (epoch + 1) % t.checkpoint_every == 0 or epoch + 1 == t.num_epochs:
                training.checkpoint(run.checkpoint, epoch + 1)
            elif preemption.requested():  # pre-empted: an extra checkpoint at this epoch boundary
                training.checkpoint(run.checkpoint, epoch + 1)
            if preemption.requested() and epoch + 1 < t.num_epochs:
                raise preemption.StopRequested(preemption.stop_message(epoch + 1))
            bar.update(bar_task, advance=1, description=f"{label} ep{epoch}"
                       + (f" sr={training.evals_so_far[-1]:.2f}" if evaluated else ""))


def _evaluate_epoch(run: _Run, training: _Training, epoch: int, envs, tracker) -> None:
    """Roll out the EMA policy (DP3's protocol, `mbabench.evaluate`), score its open-loop action error on
    the held-out episode, and log the episodes, the predicted motion and the evaluation's row.

    The rollouts' time counts in the run's wall time; the freed memory of the epoch (activations,
    gradients) goes back before the envs render, and the rollouts' before training resumes.
    """
    from mbabench.evaluate import evaluate

    prof, dev, folder, step = run.prof, run.dev, run.folder, training.step
    release_freed_memory()
    training.ema.copy_to(training.eval_policy.parameters())
    policy = training.eval_policy.eval()
    outcome = evaluate(policy, run.spec, prof.eval, device=dev, use_pc_color=prof.dp3.use_pc_color,
                       video_dir=folder / C.RUN_VIDEOS, video_prefix=f"epoch{epoch:04d}_", precision=training.precision,
                       envs=envs)
    with autocast(dev, training.precision):
        val_mse = open_loop_action_mse(policy, training.val_dataset, dev, seed=run.seed)
    training.wall += outcome.eval_time_s
    training.evals_so_far.append(outcome.success_rate)
    results.append_episodes(folder, [{"epoch": epoch, **row} for row in outcome.episodes])
    results.append_motion(folder, [{"epoch": epoch, **row} for row in outcome.motion])
    eval_row = {"epoch": epoch, "step": step, "success_rate": outcome.success_rate,
                "n_episodes": len(outcome.episodes), "mean_return": outcome.mean_return,
                "top5_so_far": results.top_k_mean(training.evals_so_far, 5), "eval_time_s": outcome.eval_time_s,
                "protocol": outcome.protocol, "val_action_mse": val_mse,
                "motion_translation_error": outcome.motion_translation_error,
                "motion_rotation_error_deg": outcome.motion_rotation_error_deg}
    results.append_evals(folder, [eval_row])
    release_freed_memory()
    tracker.log_scalars("eval", eval_row, step)
    for k, path in enumerate(outcome.videos):
        tracker.log_video(f"eval/video_{k}", path, step)


def _write_result(run: _Run, training: _Training) -> None:
    """result.json, the run's one verdict (top-5 of its evaluations, DP3's metric): written last, so
    a folder with it holds a finished run."""
    evals = results.read_table(run.folder, C.RUN_EVALS)
    if len(evals) == 0:
        raise MbabenchError(f"{run.folder}: the run finished without any evaluation (eval.rollout_every > num_epochs?)")
    success = evals["success_rate"]
    best = int(success.values.argmax())
    results.RunResult(task=run.spec.id, policy=run.policy, profile=run.profile_name, seed=run.seed,
                      top5_success=results.top_k_mean(success, 5),
                      final_success=float(success.iloc[-1]), best_success=float(success.max()),
                      best_epoch=int(evals["epoch"].iloc[best]), n_evals=len(evals), epochs=run.prof.training.num_epochs,
                      wall_time_s=training.wall, code_version=results.run_code_version(run.folder),
                      suite_version=C.SUITE_VERSION[run.spec.suite], hardware="; ".join(dict.fromkeys(training.hardware)),
                      demo_seed=run.demo_seed).write(run.folder)


def _progress(enabled: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("loss {task.fields[loss]:.4f}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), disable=not enabled)
