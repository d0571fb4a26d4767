"""One training loop for all four policies: DP3's protocol (docs/protocol.md#optimiser-and-schedule), resumable.

`train_run` builds the policy from a profile, fits its normalizer on the demo store, trains with
AdamW + diffusers' cosine schedule (warmup) + an EMA of the weights, evaluates the EMA policy at
the end of every epoch with `epoch % rollout_every == 0` (DP3: 0, 200, ..., 2800), logs every epoch
and evaluation to the run folder's Parquet files, and writes `result.json` only when done.

Checkpoints hold state dicts only (model, EMA, optimizer, LR scheduler, the torch / numpy / python
/ dataloader RNG states) and are written atomically after every evaluation, every
`checkpoint_every` epochs, at the end and when a sweep worker is asked to stop (mbabench.preemption); a resumed run continues at the next epoch and produces
exactly the losses the uninterrupted run would have.
"""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path

import numpy as np
import torch

from mbabench import constants as C
from mbabench import preemption, results
from mbabench.checkpoint import make_ema, rng_state, seed_everything, set_rng_state, truncate_log
from mbabench.devices import hardware_label, resolve_device
from mbabench.demos.dataset import MOTION_LEAD, DemoDataset
from mbabench.demos.store import store_path
from mbabench.environment import environment
from mbabench.errors import MbabenchError, RunFailed
from mbabench.io import check_writable_dir, read_json, torch_load, torch_save, write_json
from mbabench.memory import release_freed_memory
from mbabench.policies import build_task_policy, resolve_policy, uses_object_motion
from mbabench.policies.encoders import compile_hot_path, set_fast_path
from mbabench.precision import autocast, resolve_precision
from mbabench.profiles import Profile, profile_to_dict, stored_profile_differences, task_profile
from mbabench.tasks import TaskSpec, get_task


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


def train_run(task: str, policy: str, seed: int, profile: str = "smoke", out: Path = Path("runs"), demos: Path = Path("data"),
              overrides: dict | None = None, resume: bool = True, device: str = "auto", progress: bool = True,
              logger: str = "none", demo_seed: int = 0, overwrite: bool = False) -> Path:
    """Train (or resume, or return if already done) one run; returns its folder.

    `demo_seed` picks the demo set (the store `generate-demos --seed demo_seed` writes): a second axis of
    replication next to the training `seed`, recorded in config.json and result.json.

    `resume=False` discards an unfinished run's progress; a finished run (result.json) is discarded
    only with `overwrite` as well, and only once the new run's settings, demos and device are known good.
    `logger` (none, tensorboard, wandb) mirrors the Parquet logs and the rollout videos to an
    experiment tracker in the run folder (`mbabench.tracking`).
    """
    from mbabench.evaluate import evaluate
    from mbabench.tracking import check_logger, make_tracker

    spec = get_task(task)
    policy_spec = resolve_policy(policy)  # a name, or package.module:NAME of a plug-in
    policy = policy_spec.name
    if not 0 <= seed < 2**32:
        raise MbabenchError(f"--seed must be between 0 and 2**32 - 1, got {seed}")
    if not 0 <= demo_seed < 2**31:
        raise MbabenchError(f"--demo-seed must be between 0 and 2**31 - 1, got {demo_seed}")
    prof = task_profile(spec, profile, overrides)
    dev = resolve_device(device)
    check_logger(logger)
    folder = results.run_dir(out, spec.id, policy, profile, seed, demo_seed)
    ckpt_path = folder / C.RUN_CHECKPOINT
    if overwrite and resume:
        raise MbabenchError("--overwrite discards a finished run to train it again: give it with --no-resume")
    done = results.is_done(folder)
    if done and not resume and not overwrite:
        raise MbabenchError(f"{folder} holds a finished run ({C.RUN_RESULT}); --no-resume keeps it: add --overwrite "
                            "to discard it and train again, or give another --out")
    check_writable_dir(folder)
    config = {"task": spec.id, "policy": policy, "seed": seed, "demo_seed": demo_seed, "profile": profile_to_dict(prof),
              "code_version": results.code_version(), "suite_version": C.SUITE_VERSION[spec.suite],
              "environments": [environment()]}  # one per sitting, never compared on resume (mbabench.environment)
    if not policy_spec.builtin:  # which package (and version) made the policy; not compared on resume
        config[C.RUN_PLUGIN] = policy_spec.origin()
    # A finished run, or one with a checkpoint to resume, keeps the settings it was made with: the folder
    # is named by task, policy, profile and seed only, so other --set values must not reuse or extend it.
    # Without a checkpoint a run restarts at epoch 0 (its log rows are dropped below), so a config.json
    # left by a run that died or was refused before checkpointing never blocks a new configuration.
    if resume and (done or ckpt_path.exists()):
        differences = stored_profile_differences(folder, prof)
        if differences:
            shown = "; ".join(differences[:3]) + (f"; and {len(differences) - 3} more" if len(differences) > 3 else "")
            raise MbabenchError(f"{folder}: the {'finished' if done else 'existing'} run used other settings ({shown}): "
                                "give another --out for these settings, or pass --no-resume to train this run over")
        if done:
            return folder
        if (folder / C.RUN_CONFIG).exists():  # config.json keeps the code (and plug-in) the run started with
            started = read_json(folder / C.RUN_CONFIG)
            config["code_version"] = started.get("code_version", config["code_version"])
            config["environments"] = [*started.get("environments", []), *config["environments"]]
            if C.RUN_PLUGIN in started:
                config[C.RUN_PLUGIN] = started[C.RUN_PLUGIN]
    seed_everything(seed)
    model = build_task_policy(policy, spec, prof)
    dataset = make_dataset(policy, spec, prof, Path(demos), model, demo_seed)
    if not resume:  # start over: the user asked to discard this run's progress (once its inputs are known good)
        for name in (C.RUN_CHECKPOINT, C.RUN_TRAIN_LOG, C.RUN_EVALS, C.RUN_EPISODES, C.RUN_MOTION, C.RUN_RESULT):
            (folder / name).unlink(missing_ok=True)
    model.fit_normalizer(dataset.fit_arrays())
    val_dataset = dataset.split_view("val")
    model.to(dev)
    t = prof.training
    precision = resolve_precision(t.precision, dev)
    set_fast_path(model, t.fast_path)
    if t.compile:
        compile_hot_path(model)  # copied into eval_policy below
    loader_gen = torch.Generator().manual_seed(seed)
    if dev.type == "cuda" and t.num_workers == 0:
        dataset.to(dev)  # demo stores are MBs to a few GBs: gather the batches on the GPU
    # The same shuffling as before (RandomSampler on loader_gen); each batch is one gather per key
    # (DemoDataset.__getitems__), not batch_size __getitem__ calls and a collate.
    loader = torch.utils.data.DataLoader(dataset, batch_size=t.batch_size, shuffle=True, generator=loader_gen,
                                         num_workers=t.num_workers, collate_fn=DemoDataset.collate,
                                         pin_memory=dev.type == "cuda" and dataset.device.type == "cpu",
                                         persistent_workers=t.num_workers > 0)
    # foreach: one multi-tensor update instead of a Python loop over ~100 parameters (CPU's default);
    # bitwise the same parameters here, ~10% of the optimizer step (`fused` was 3x faster but not exact)
    optimizer = torch.optim.AdamW(model.parameters(), lr=t.lr, betas=t.betas, eps=t.eps, weight_decay=t.weight_decay, foreach=True)
    from diffusers.optimization import get_scheduler

    steps_per_epoch = len(loader) if t.max_steps_per_epoch is None else min(len(loader), t.max_steps_per_epoch)
    lr_scheduler = get_scheduler("cosine", optimizer, num_warmup_steps=t.lr_warmup_steps,
                                 num_training_steps=steps_per_epoch * t.num_epochs)
    ema = make_ema(model, prof)
    ema.to(dev)
    start_epoch, step, wall = 0, 0, 0.0
    hardware = [hardware_label(dev)]  # every sitting's, in order: `wall` sums over them
    evals_so_far: list[float] = []
    if resume and ckpt_path.exists():
        # Loaded on the CPU: the RNG states must come back as CPU tensors (a GPU-mapped checkpoint made
        # every resume on a GPU fail); load_state_dict copies the weights and optimizer state to `dev`.
        ckpt = torch_load(ckpt_path, map_location="cpu")
        model.load_state_dict(ckpt["model"])
        ema.load_state_dict(ckpt["ema"])
        ema.to(dev)
        optimizer.load_state_dict(ckpt["optimizer"])
        lr_scheduler.load_state_dict(ckpt["lr_scheduler"])
        set_rng_state(ckpt["rng"], loader=loader_gen)
        start_epoch, step, wall = int(ckpt["epoch"]), int(ckpt["step"]), float(ckpt["wall_time_s"])
        hardware = [*ckpt.get("hardware", [results.HARDWARE_NOT_RECORDED]), *hardware]  # older checkpoints kept none
    # Rows logged after the checkpoint we resume from (or, with no checkpoint, any row: a run killed
    # during its epoch-0 evaluation has logged epoch 0 and restarts at 0) are written again below.
    for name in (C.RUN_TRAIN_LOG, C.RUN_EVALS, C.RUN_EPISODES, C.RUN_MOTION):
        truncate_log(folder / name, "epoch", last=start_epoch - 1)
    evals_so_far = [float(r) for r in results.read_table(folder, C.RUN_EVALS)["success_rate"]]
    write_json(folder / C.RUN_CONFIG, config | {"num_parameters": sum(p.numel() for p in model.parameters())})
    eval_policy = copy.deepcopy(model).eval()

    def checkpoint(next_epoch: int) -> None:
        _save_checkpoint(ckpt_path, {
            "model": model.state_dict(), "ema": ema.state_dict(), "optimizer": optimizer.state_dict(),
            "lr_scheduler": lr_scheduler.state_dict(), "rng": rng_state(loader=loader_gen),
            "epoch": next_epoch, "step": step, "wall_time_s": wall, "hardware": hardware})

    bar = _progress(progress)
    tracker = make_tracker(logger, folder, str(results.RunKey(spec.id, policy, profile, seed, demo_seed)), config)
    from mbabench.evaluate import EvalEnvs

    with bar, tracker, EvalEnvs(spec, prof.eval) as envs:
        task_id = bar.add_task(f"{spec.id} {policy} s{seed}", total=t.num_epochs, completed=start_epoch, loss=float("nan"))
        for epoch in range(start_epoch, t.num_epochs):
            t0 = time.time()
            model.train()
            sums = {"loss": 0.0, "loss_action": 0.0, "loss_object": 0.0}
            n_batches = 0
            for batch in loader:
                if n_batches == steps_per_epoch:
                    break
                batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
                with autocast(dev, precision):
                    losses = model.compute_loss(batch)
                losses["loss"].backward()
                optimizer.step()
                optimizer.zero_grad(set_to_none=True)
                lr_scheduler.step()
                ema.step(model.parameters())
                step += 1
                n_batches += 1
                for k in sums:
                    sums[k] += float(losses[k].detach()) if k in losses else float("nan")
                bar.update(task_id, loss=float(losses["loss"].detach()))
            epoch_time = time.time() - t0
            wall += epoch_time
            means = {k: v / max(n_batches, 1) for k, v in sums.items()}
            if not math.isfinite(means["loss"]):  # the per-step losses are already summed on the host: no extra sync
                raise RunFailed(f"{folder}: the training loss became {means['loss']} in epoch {epoch} (step {step}); "
                                    "the run is stopped (no result written): lower training.lr or check the demos")
            train_row = {"epoch": epoch, "step": step, **means, "lr": lr_scheduler.get_last_lr()[0],
                         "epoch_time_s": epoch_time, "wall_time_s": wall}
            results.append_train_log(folder, [train_row])
            tracker.log_scalars("train", train_row, step)
            evaluated = epoch % prof.eval.rollout_every == 0
            if evaluated:
                release_freed_memory()  # the epoch's activations and gradients, before the envs render
                ema.copy_to(eval_policy.parameters())
                eval_policy.eval()
                outcome = evaluate(eval_policy, spec, prof.eval, device=dev, use_pc_color=prof.dp3.use_pc_color,
                                   video_dir=folder / C.RUN_VIDEOS, video_prefix=f"epoch{epoch:04d}_", precision=precision, envs=envs)
                with autocast(dev, precision):
                    val_mse = open_loop_action_mse(eval_policy, val_dataset, dev, seed=seed)
                wall += outcome.eval_time_s
                evals_so_far.append(outcome.success_rate)
                results.append_episodes(folder, [{"epoch": epoch, **row} for row in outcome.episodes])
                results.append_motion(folder, [{"epoch": epoch, **row} for row in outcome.motion])
                eval_row = {"epoch": epoch, "step": step, "success_rate": outcome.success_rate,
                            "n_episodes": len(outcome.episodes), "mean_return": outcome.mean_return,
                            "top5_so_far": results.top_k_mean(evals_so_far, 5), "eval_time_s": outcome.eval_time_s,
                            "protocol": outcome.protocol, "val_action_mse": val_mse,
                            "motion_translation_error": outcome.motion_translation_error,
                            "motion_rotation_error_deg": outcome.motion_rotation_error_deg}
                results.append_evals(folder, [eval_row])
                release_freed_memory()
                tracker.log_scalars("eval", eval_row, step)
                for k, path in enumerate(outcome.videos):
                    tracker.log_video(f"eval/video_{k}", path, step)
            if evaluated or (epoch + 1) % t.checkpoint_every == 0 or epoch + 1 == t.num_epochs:
                checkpoint(epoch + 1)
            elif preemption.requested():  # pre-empted: an extra checkpoint at this epoch boundary
                checkpoint(epoch + 1)
            if preemption.requested() and epoch + 1 < t.num_epochs:
                raise preemption.StopRequested(preemption.stop_message(epoch + 1))
            bar.update(task_id, advance=1, description=f"{spec.id} {policy} s{seed} ep{epoch}"
                       + (f" sr={evals_so_far[-1]:.2f}" if evaluated else ""))

    evals = results.read_table(folder, C.RUN_EVALS)
    if len(evals) == 0:
        raise MbabenchError(f"{folder}: the run finished without any evaluation (eval.rollout_every > num_epochs?)")
    best = int(evals["success_rate"].values.argmax())
    results.RunResult(task=spec.id, policy=policy, profile=profile, seed=seed,
                      top5_success=results.top_k_mean(evals["success_rate"], 5),
                      final_success=float(evals["success_rate"].iloc[-1]), best_success=float(evals["success_rate"].max()),
                      best_epoch=int(evals["epoch"].iloc[best]), n_evals=len(evals), epochs=t.num_epochs,
                      wall_time_s=wall, code_version=results.run_code_version(folder),
                      suite_version=C.SUITE_VERSION[spec.suite], hardware="; ".join(dict.fromkeys(hardware)),
                      demo_seed=demo_seed).write(folder)
    return folder


def _progress(enabled: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("loss {task.fields[loss]:.4f}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), disable=not enabled)
