"""Sweeps: a plan of independent runs (tasks x policies x seeds), executed locally or on Ray, resumable.

    plan.py          filters -> RunKey list; remaining-time estimate for --dry-run
    progress.py      how far each run has got (state, epochs, last evaluation) for --dry-run and the estimate
    state.py         per-run state on disk (pending / running / done / failed) and the resume rules
    worker.py        one run in its own process (calls the trainer with resume=True)
    local.py         up to K worker processes on this machine, retries, live progress
    ray_executor.py  the same plan as Ray tasks (one GPU per run when the cluster has GPUs)
    slurm_executor.py  the same plan as a Slurm job array through submitit (pre-emption checkpoints and requeues)

`sweep_grids` (the grids of a study or of the filters), then `dry_run` or `run_grids` (one or several grids, a
study's) and `outcome_lines` are what the `mbabench sweep` verb calls; `run_sweep` runs one grid.
"""

from __future__ import annotations

import math
from pathlib import Path

from rich.console import Console

from mbabench.errors import MbabenchError
from mbabench.sweep.local import SweepOutcome, run_local
from mbabench.sweep.plan import Estimate, Plan, combined, estimate, make_plan

EXECUTORS = ("local", "ray", "slurm")

__all__ = ["EXECUTORS", "Estimate", "Plan", "SweepOutcome", "check_plugins", "check_settings", "check_sweep_args", "combined", "dry_run",
           "ensure_demos", "estimate", "generate_command", "make_plan", "outcome_lines", "run_grids", "run_sweep",
           "sweep_grids"]


def missing_demos(plan: Plan, demos: Path | str) -> list[tuple]:
    """(task, demo seed) of the plan (with runs still to do) whose demo store is absent or incomplete."""
    from mbabench.demos.store import is_complete, store_path

    todo = dict.fromkeys((k.task, k.demo_seed) for k in plan.pending())
    specs = {t.id: t for t in plan.tasks}
    return [(specs[task], seed) for task, seed in todo if not is_complete(store_path(demos, task, seed))]


def generate_command(missing: list[tuple], demos: Path | str) -> str:
    """The `generate-demos` command(s) that make the missing stores: one per demo seed."""
    by_seed: dict[int, list[str]] = {}
    for spec, seed in missing:
        by_seed.setdefault(seed, []).append(spec.id)
    return "; ".join(f"mbabench generate-demos --tasks {','.join(ids)} --out {demos}" + (f" --seed {seed}" if seed else "")
                     for seed, ids in sorted(by_seed.items()))


def ensure_demos(plan: Plan, demos: Path | str, generate: bool = True, console: Console | None = None,
                 workers: int = 1) -> None:
    """Generate the demos the plan needs (each demo seed its own store), or (generate=False) name the exact
    command that would."""
    missing = missing_demos(plan, demos)
    if not missing:
        return
    if not generate:
        raise MbabenchError(f"{len(missing)} demo store(s) are missing or incomplete under {demos}: "
                            f"run `{generate_command(missing, demos)}` first")
    from mbabench.demos.generate import generate as generate_demos

    console = console or Console()
    for seed in sorted({s for _, s in missing}):
        specs = [t for t, s in missing if s == seed]
        ids = ",".join(t.id for t in specs)
        console.print(f"generating demos for {len(specs)} task(s): {ids}" + (f" (demo seed {seed})" if seed else ""),
                      highlight=False)
        console.print(generate_demos(specs, seed=seed, out=Path(demos), workers=max(1, min(workers, len(specs))),
                                     console=console))
    still = missing_demos(plan, demos)
    if still:
        raise MbabenchError(f"demo generation left {len(still)} store(s) incomplete: "
                            f"{','.join(t.id + (f' (demo seed {s})' if s else '') for t, s in still)}")


def check_settings(plan: Plan, overrides: dict | None) -> None:
    """Refuse a sweep whose settings differ from those its finished or checkpointed runs were made with.

    Run folders are named by task, policy, profile, seed and demo set, not by `--set` values: without this a
    sweep with other overrides (`--set mba.fusion=official`) into the same `--out` counted the runs
    made with the old ones as done and reported them as its own."""
    from mbabench import constants as C

    folders = {k: plan.folder(k) for k in plan.runs}
    started = [k for k, f in folders.items() if (f / C.RUN_CONFIG).exists()
               and ((f / C.RUN_RESULT).exists() or (f / C.RUN_CHECKPOINT).exists())]
    conflicts = [(k, d) for k in started if (d := plan.settings_differences(k, overrides))]
    if conflicts:
        key, differences = conflicts[0]
        raise MbabenchError(f"{len(conflicts)} run(s) under {plan.out} were made with other settings than this sweep's "
                            f"(e.g. {key}: {'; '.join(differences[:2])}): give another --out for these settings")


def check_plugins(plan: Plan, overrides: dict | None) -> None:
    """Refuse a plug-in that breaks the policy contract before any run starts: otherwise its runs would fail
    (with every retry) after the built-ins' runs had trained. Checked on the runs still to do, once per
    policy, profile and task (the registry skips shapes it has checked)."""
    from mbabench.policies import check_task_policy, resolve_policy
    from mbabench.profiles import task_profile

    specs = {t.id: t for t in plan.tasks}
    seen = set()
    for key in plan.pending():
        if (key.policy, key.profile, key.task) in seen or resolve_policy(key.policy).builtin:
            continue
        seen.add((key.policy, key.profile, key.task))
        spec = specs[key.task]
        check_task_policy(key.policy, spec, task_profile(spec, key.profile, overrides))


def check_sweep_args(*, executor: str = "local", workers: int = 1, retries: int = 1, device: str = "auto",
                     cpus_per_run: float = 1.0, gpus_per_run: float | None = None, logger: str = "none") -> None:
    """The sweep's own options, checked before anything runs (and by `--dry-run`, which runs nothing)."""
    from mbabench.tracking import check_logger

    check_logger(logger)
    if executor not in EXECUTORS:
        raise MbabenchError(f"unknown executor {executor!r}; valid: {', '.join(EXECUTORS)}")
    if workers < 1:
        raise MbabenchError(f"--workers must be at least 1, got {workers}")
    if retries < 0:
        raise MbabenchError(f"--retries must be non-negative, got {retries}")
    if not (math.isfinite(cpus_per_run) and cpus_per_run > 0):
        raise MbabenchError(f"--cpus-per-run must be a positive number, got {cpus_per_run:g}")
    if gpus_per_run is not None and not 0 <= gpus_per_run <= 1:  # NaN fails this too
        # a run trains on one device: more would sit idle; a fraction packs runs onto a GPU
        raise MbabenchError(f"--gpus-per-run must be between 0 and 1 (a run trains on one GPU), got {gpus_per_run:g}")
    from mbabench.devices import check_device_name, resolve_device

    check_device_name(device)
    if executor == "local" and device.startswith("cuda"):  # a Ray driver need not have its workers' GPUs
        resolve_device(device)


def run_sweep(plan: Plan, *, executor: str = "local", demos: Path | str = Path("data"), generate: bool = True,
              workers: int = 1, retries: int = 1, device: str = "auto", overrides: dict | None = None,
              address: str | None = None, cpus_per_run: float = 1.0, gpus_per_run: float | None = None,
              trainer: str | None = None, console: Console | None = None, logger: str = "none",
              wait_for_others: bool = True, slurm=None) -> SweepOutcome:
    """Bring every run of the plan to done (or failed after its retries); safe to call again after any crash.
    `wait_for_others=False` (local executor): return once nothing is left to start, leaving runs another
    live sweep owns as `busy` instead of watching them (Ray never waits for them). `slurm`: the Slurm
    executor's `SlurmOptions` (partition, account, time limit, ...)."""
    check_sweep_args(executor=executor, workers=workers, retries=retries, device=device, cpus_per_run=cpus_per_run,
                     gpus_per_run=gpus_per_run, logger=logger)
    console = console or Console()
    from mbabench.sweep.state import claim_lock, reconcile

    check_settings(plan, overrides)
    check_plugins(plan, overrides)
    if executor == "slurm":
        from mbabench.sweep.slurm_executor import check_can_submit

        check_can_submit(slurm)
    for key in plan.runs:  # state files a killed sweep left behind now say what the folders hold
        folder = plan.folder(key)
        if folder.is_dir():
            with claim_lock(folder):
                reconcile(folder)
    from mbabench.sweep.local import usable_cores

    # a cluster's --workers counts its jobs, but missing demos are generated here, on the driver's cores
    demo_workers = workers if executor == "local" else min(workers, usable_cores())
    ensure_demos(plan, demos, generate=generate, console=console, workers=demo_workers)
    if executor == "slurm":
        from mbabench.sweep.slurm_executor import run_slurm

        return run_slurm(plan, demos=Path(demos), retries=retries, device=device, overrides=overrides,
                         cpus_per_run=cpus_per_run, gpus_per_run=gpus_per_run, trainer=trainer, console=console,
                         logger=logger, options=slurm)
    if executor == "ray":
        from mbabench.sweep.ray_executor import run_ray

        return run_ray(plan, demos=Path(demos), retries=retries, device=device, overrides=overrides,
                       address=address, cpus_per_run=cpus_per_run, gpus_per_run=gpus_per_run, trainer=trainer,
                       console=console, logger=logger)
    return run_local(plan, demos=Path(demos), workers=workers, retries=retries, device=device,
                     wait_for_others=wait_for_others,
                     overrides=overrides, trainer=trainer, console=console, logger=logger)


def run_grids(grids, *, executor: str = "local", **kwargs) -> SweepOutcome:
    """Run several (plan, overrides) grids, a study's, as one sweep; `kwargs` as `run_sweep`'s.

    With several grids the local executor first starts every run no other sweep owns, grid after grid,
    without waiting on the runs others own (a worker would sit idle while a later grid has work), then
    waits for those (taking over any whose owner dies). Each run gets its retries once either way."""
    import dataclasses

    outcome = SweepOutcome()
    wait_now = len(grids) == 1 or executor != "local"
    for plan, overrides in grids:  # every grid's plug-ins, before the first grid's runs start
        check_plugins(plan, overrides or None)

    def sweep(selected, wait: bool) -> None:
        for plan, overrides in selected:
            o = run_sweep(plan, executor=executor, overrides=overrides or None, wait_for_others=wait, **kwargs)
            outcome.done += o.done
            outcome.ran += o.ran
            outcome.failed.update(o.failed)
            outcome.busy += o.busy

    sweep(grids, wait_now)
    if outcome.busy and not wait_now:
        busy, outcome.busy = set(outcome.busy), []
        sweep([(dataclasses.replace(p, runs=tuple(k for k in p.runs if k in busy)), o)
               for p, o in grids if any(k in busy for k in p.runs)], True)
    return outcome


def sweep_grids(*, study: str | None = None, suite: str | None = None, group: str | None = None,
                tasks: str | None = None, policies: str | None = None, seeds: str | None = None,
                demo_seeds: str | None = None, profile: str | None = None, out: Path | str | None = None,
                overrides: dict | None = None) -> tuple[list[tuple[Plan, dict | None]], list[str]]:
    """The (plan, overrides) grids a sweep runs and the lines that introduce them: a named study's runs not yet
    finished (none once every selected one is), or the one grid of the filters (profile cpu, folder runs)."""
    if study is None:
        from mbabench import constants as C

        return [(make_plan(suite=suite, group=group, tasks=tasks, policies=policies, seeds=seeds, demo_seeds=demo_seeds,
                           profile=profile or "cpu", out=out or Path(C.DEFAULT_OUT), overrides=overrides), overrides)], []
    from mbabench.sweep.study import load_study

    if suite is not None or group is not None or profile is not None:
        raise MbabenchError("--study fixes the tasks and the profile: use --tasks/--policies/--seeds to run a subset, "
                            "not --suite/--group/--profile")
    st = load_study(study)
    grids, reused = st.pending_plans(out=out, tasks=tasks, policies=policies, seeds=seeds, demo_seeds=demo_seeds,
                                     extra_overrides=overrides)
    lines = [f"study {st.name} ({st.path}): {len(grids)} grid(s), profile {st.profile}"
             + (f"; {reused} finished run(s) taken from {', '.join(map(str, st.summaries(out)))}" if reused else "")]
    return grids, lines + ([] if grids else [f"every selected run of study {st.name} is finished"])


def dry_run(grids, demos: Path | str, workers: int | None) -> list:
    """What `sweep --dry-run` prints, after the checks the real sweep would make: the progress tables, the time
    estimate (`workers` None: a cluster executor) and the demo stores it would generate first."""
    from mbabench.sweep.progress import estimate_text, plan_progress, progress_tables

    for p, o in grids:  # what the real sweep would refuse
        check_settings(p, o)
        check_plugins(p, o)
    plan = combined(grids)
    progress = plan_progress(plan.runs, plan.out)  # read once: the tables and the estimate both use it
    est = estimate(plan, workers=workers or 1, progress=progress)
    lines = [*progress_tables(progress, plan.out), estimate_text(est, progress, workers)]
    if missing := missing_demos(plan, demos):
        lines.append(f"demos missing for {len(missing)} store(s): generated first, or run "
                     f"`{generate_command(missing, demos)}`")
    return lines


def outcome_lines(outcome: SweepOutcome, plan: Plan) -> tuple[list[str], list[str]]:
    """(for stdout, for stderr): how many runs are done, and each failure with its log, and the runs another
    live sweep holds."""
    from rich.markup import escape

    done = [f"{len(outcome.done) + len(outcome.ran)}/{len(plan)} runs done ({len(outcome.ran)} by this invocation), "
            f"{len(outcome.failed)} failed, results in {plan.out}"]
    errors = [f"[red]failed[/] {key}: {escape(error)}  (log: {plan.folder(key) / 'worker.log'})"
              for key, error in outcome.failed.items()]
    if outcome.busy:
        errors.append(f"{len(outcome.busy)} run(s) are owned by another live sweep or trainer; run this command again later")
    return done, errors
