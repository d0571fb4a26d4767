"""The `mbabench` command line: one short function per verb; the library does the work.

Every verb parses its options (the shared ones are declared once, in `cli_options`), calls the library and prints
what it returns with rich; the `bench` group's verbs live beside their benchmarks (`bench/cli.py`). Library errors
(`MbabenchError`) become a one-line message and exit code 2; `main` maps every outcome to the exit status of
docs/exit-codes.md (`exit_status`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from mbabench import constants as C
from mbabench.bench.cli import bench_app
from mbabench.cli_options import (DemosOption, DeviceOption, EvalSetOption, GroupOption, LeRobotFormatOption, LoggerOption,
                                  ProfileOption, RunOption, SetOption, StoresOutOption, SuiteOption, TasksOption)
from mbabench.errors import MbabenchError
from mbabench.exit_status import EXIT_BUSY, EXIT_FAILED, add_epilogs, run
from mbabench.io import check_writable_dir, check_writable_file

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Benchmark harness for Motion Before Action (MBA).")
app.add_typer(bench_app, name="bench")
console = Console()
err_console = Console(stderr=True)


def _print(*lines) -> None:
    """Text lines unwrapped (a sweep's log in a file is read with grep); tables as rich lays them out."""
    for line in lines:
        console.print(line, highlight=False, soft_wrap=isinstance(line, str))


# ---------------------------------------------------------------- registry
@app.command("tasks")
def tasks_cmd(suite: SuiteOption = None, group: GroupOption = None) -> None:
    """List the benchmark tasks with their merged registry settings."""
    from mbabench.tasks import select_tasks

    chosen = select_tasks(suite=suite, group=group)
    table = Table(title=f"{len(chosen)} tasks")
    for col in ("id", "group", "env id", "expert", "demos", "ep len", "camera", "points", "object"):
        table.add_column(col)
    for t in chosen:
        table.add_row(t.id, t.group, t.env_id, t.expert, str(t.num_demos), str(t.episode_length), t.camera, str(t.num_points), t.object)
    console.print(table)


# ---------------------------------------------------------------- demos (suites, experts, demo store)
@app.command("generate-demos")
def generate_demos_cmd(
    suite: SuiteOption = None, tasks: TasksOption = None, group: GroupOption = None,
    episodes: Optional[int] = typer.Option(None, help="demos per task (default: the registry's num_demos)"),
    seed: int = typer.Option(0, help="base seed; k > 0 makes demo set k, <suite>/<task>.demo<k>.zarr (train --demo-seed)"),
    out: StoresOutOption = Path("data"),
    workers: int = typer.Option(1, help="tasks generated in parallel processes"),
    expert: Optional[Path] = typer.Option(None, help="an expert kind (e.g. adroit_scripted) or the learned experts' "
                                          "folder (default data/experts; Adroit without VRL3: adroit_scripted)"),
    dexart_expert: str = typer.Option("auto", help="DexArt: ppo, scripted (privileged controller) or auto (PPO if trained)"),
    no_filter: bool = typer.Option(False, "--no-filter", help="keep every episode (skip DP3's success filter; for tests)"),
    force: bool = typer.Option(False, help="regenerate stores that are already complete"),
) -> None:
    """Run the expert agents and store demos (with object poses) in DP3's zarr layout."""
    from mbabench.demos.generate import generate
    from mbabench.tasks import select_tasks

    if suite is None and tasks is None:
        raise MbabenchError("give --suite or --tasks (e.g. --suite metaworld)")
    chosen = select_tasks(suite=suite, group=group, tasks=tasks)
    if expert is not None:
        from mbabench.experts import KINDS

        if str(expert) not in KINDS and not expert.exists():
            raise MbabenchError(f"--expert {expert}: neither an expert kind ({', '.join(KINDS)}) nor an existing "
                                "checkpoint folder")
    console.print(generate(chosen, episodes=episodes, seed=seed, out=out, workers=workers, expert=expert,
                           filter_demos=not no_filter, force=force, console=console, dexart_expert=dexart_expert))


@app.command("export-demos")
def export_demos_cmd(
    tasks: str = typer.Option(..., help="comma-separated task ids (e.g. metaworld/drawer-open,dexart/laptop)"),
    format_: LeRobotFormatOption = "lerobot", demos: DemosOption = Path("data"),
    out: Path = typer.Option(..., help="folder for <suite>/<task>/ (one dataset per task)"),
    fps: int = typer.Option(10, help="frame rate written into the dataset and its videos"),
    force: bool = typer.Option(False, help="write over datasets that already exist"),
) -> None:
    """Write demo stores as LeRobotDatasets (docs/lerobot.md)."""
    from mbabench.demos.lerobot import export_tasks
    from mbabench.tasks import select_tasks

    _check_format(format_)
    for path in export_tasks([t.id for t in select_tasks(tasks=tasks)], demos, out, fps=fps, force=force):
        _print(f"wrote {path}")


@app.command("import-demos")
def import_demos_cmd(
    source: Path = typer.Option(..., "--from", help="a LeRobotDataset folder (meta/info.json, data/, videos/)"),
    task: str = typer.Option(..., help="the task the demos are of (e.g. metaworld/drawer-open): names the store"),
    format_: LeRobotFormatOption = "lerobot",
    policies: str = typer.Option("all", help="the policies the store must serve (dp, dp_mba, dp3, dp3_mba or all): "
                                 "a dataset lacking a feature one of them needs is refused"),
    out: StoresOutOption = Path("data"),
    force: bool = typer.Option(False, help="replace a complete store"),
) -> None:
    """Build a demo store from a LeRobotDataset (docs/lerobot.md)."""
    from mbabench.demos.lerobot import import_into
    from mbabench.policies import POLICIES
    from mbabench.tasks import get_task, split_commas

    _check_format(format_)
    chosen = list(POLICIES) if policies == "all" else split_commas(policies)
    _print(f"wrote {import_into(source, get_task(task).id, out, chosen, force=force)}")


def _check_format(format_: str) -> None:
    if format_ != "lerobot":
        raise MbabenchError(f"unknown --format {format_!r}; valid: lerobot")


# ---------------------------------------------------------------- experts (train-expert)
@app.command("train-expert")
def train_expert_cmd(
    task: str = typer.Option(..., help="an Adroit or DexArt task id, e.g. adroit/door"),
    profile: str = typer.Option("cpu", help="paper, cpu or smoke"),
    set_: Optional[list[str]] = typer.Option(None, "--set", help="override an expert setting, e.g. --set "
                                             "ppo.warm_start_dagger_rounds=6 (DexArt) or --set vrl3.frames=2400 (Adroit) "
                                             "(repeatable; the fields: docs/suites-and-experts.md#expert-settings)"),
    out: Path = typer.Option(Path("data/experts"), help="folder for <suite>/<task>/ expert checkpoints"),
    device: str = typer.Option("auto", help="auto (VRL3: a GPU if any; PPO: the CPU), cpu or cuda[:k]"),
    resume: bool = typer.Option(True, help="continue from the latest checkpoint if one exists (with the settings it "
                                           "was trained with, but for the budget and evaluation periods)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="with --no-resume: discard a trained expert's checkpoint "
                                   "(refused without it) and train it again"),
    encoder: Optional[Path] = typer.Option(None, help="VRL3: pretrained encoder weights (stage 1), = --set "
                                           "vrl3.encoder_weights=PATH; default from scratch"),
    demos: Optional[Path] = typer.Option(None, help="VRL3: demos for the offline stage 2 and the replay buffer: a demo "
                                         "store (data/adroit/<task>.zarr from generate-demos) or DAPG-style paths (.npz)"),
    frames: Optional[int] = typer.Option(None, help="= --set vrl3.frames=N: VRL3's environment frames"),
    timesteps: Optional[int] = typer.Option(None, help="= --set ppo.total_timesteps=N: PPO's environment timesteps"),
    warm_start: Optional[int] = typer.Option(None, help="= --set ppo.warm_start_episodes=N: scripted episodes PPO "
                                             "clones first (0 = from scratch, as DexArt)"),
    stage2_updates: Optional[int] = typer.Option(None, help="= --set vrl3.stage2_updates=N: offline updates on --demos"),
    stage2_bc_weight: Optional[float] = typer.Option(None, help="= --set vrl3.stage2_bc_weight=W: a behaviour-cloning "
                                                     "term in the actor loss of those updates"),
    eval_every: Optional[int] = typer.Option(None, help="= --set vrl3.eval_every_frames=N: frames between evaluations"),
    snapshots: bool = typer.Option(False, "--snapshots", help="= --set vrl3.snapshots=true: keep the checkpoint of "
                                   "every evaluation as <out>/<suite>/<task>/snapshots/frame<N>.pt, for eval-expert"),
) -> None:
    """Train the learned expert of an Adroit (VRL3) or DexArt (PPO) task; its settings are recorded beside the checkpoint."""
    from mbabench.experts import train_expert
    from mbabench.experts.settings import flag_overrides
    from mbabench.profiles import parse_overrides
    from mbabench.tasks import get_task

    spec = get_task(task)
    overrides = {**flag_overrides(frames=frames, timesteps=timesteps, warm_start=warm_start, stage2_updates=stage2_updates,
                                  stage2_bc_weight=stage2_bc_weight, eval_every=eval_every, snapshots=snapshots,
                                  encoder=encoder), **parse_overrides(set_)}  # a field's --set wins over its flag
    check_writable_dir(out)
    if demos is not None and (demos.is_dir() or demos.suffix == ".zarr"):  # a generate-demos store
        from mbabench.demos.store import episode_actions

        demos = episode_actions(demos, spec.id)
    ckpt = train_expert(spec, out=out, profile=profile, overrides=overrides, device=device, resume=resume, demos=demos,
                        overwrite=overwrite)
    console.print(f"expert checkpoint: {ckpt}")


@app.command("eval-expert")
def eval_expert_cmd(
    task: str = typer.Option(..., help="task id, e.g. adroit/door"),
    expert: Optional[str] = typer.Option(None, help="an expert kind (scripted, vrl3, ppo, dexart_scripted, "
                                         "adroit_scripted) or a checkpoint path; default: the task's expert"),
    episodes: int = typer.Option(30, help="episodes (episode k uses demo generation's k-th attempt seed)"),
    seed: int = typer.Option(0, help="base seed (as generate-demos --seed)"),
    out: Optional[Path] = typer.Option(None, help="per-episode Parquet (default runs/experts/<suite>/<task>/<expert>_seed<S>.parquet)"),
) -> None:
    """Score a demo expert on fixed seeds: success rate, mean return, first-success step, per-episode Parquet."""
    from mbabench.expert_eval import evaluate_expert
    from mbabench.tasks import get_task

    spec = get_task(task)
    # before the episodes: the default file's folder (named after the resolved expert) lies under this one
    check_writable_file(out) if out is not None else check_writable_dir(Path(C.DEFAULT_OUT) / "experts" / spec.suite / spec.name)
    with console.status(f"{spec.id}: evaluating") as status:
        res = evaluate_expert(spec, expert=expert, episodes=episodes, seed=seed,
                              progress=lambda k, n: status.update(f"{spec.id}: episode {k}/{n}"))
    path = out or Path(C.DEFAULT_OUT) / "experts" / spec.suite / spec.name / f"{res.expert}_seed{seed}.parquet"
    from mbabench.expert_eval import write_episodes

    write_episodes(res.episodes, path)
    dp3 = res.mean("success_dp3")  # DP3's rule differs on Adroit: the mean of the last two flags
    dp3_rule = "" if dp3 == res.success_rate else f"; {100 * dp3:.0f}% under DP3's rule"
    console.print(f"{spec.id} {res.expert} expert: success {100 * res.success_rate:.0f}% "
                  f"({sum(e['success'] for e in res.episodes):.0f}/{len(res.episodes)}, seed {seed}{dp3_rule}), "
                  f"mean return {res.mean('return'):.2f}, first success at step "
                  f"{res.mean('first_success_step', successful_only=True):.1f}, demo filter {100 * res.mean('passes_filter'):.0f}%, "
                  f"{res.mean('wall_s'):.2f} s/episode -> {path}",
                  highlight=False, soft_wrap=True)


# ---------------------------------------------------------------- policies (train, eval)
@app.command("train")
def train_cmd(
    task: str = typer.Option(..., help="task id, e.g. metaworld/hammer"),
    policy: str = typer.Option(..., help="dp, dp_mba, dp3, dp3_mba, a plug-in (`mbabench policies`) or package.module:NAME"),
    seed: int = typer.Option(0, help="training seed (DP3: 0, 1, 2)"),
    demo_seed: int = typer.Option(0, help="the demo set: generate-demos --seed's store (0: <suite>/<task>.zarr, k: "
                                          "<suite>/<task>.demo<k>.zarr)"),
    profile: ProfileOption = "cpu",
    out: Path = typer.Option(Path("runs"), help="runs folder: the run goes to <out>/<suite>/<task>/<policy>/<profile>/"
                                                "seed<k> (seed<k>-demo<d> on demo set d)"),
    demos: DemosOption = Path("data"), set_: SetOption = None,
    resume: bool = typer.Option(True, help="continue from the run's checkpoint; --no-resume starts an unfinished run over"),
    overwrite: bool = typer.Option(False, "--overwrite", help="with --no-resume: also discard a finished run (result, "
                                   "logs, checkpoint), once the new run's settings and demos are checked"),
    device: DeviceOption = "auto",
    progress: bool = typer.Option(True, help="show a progress bar"),
    logger: LoggerOption = "none",
) -> None:
    """Train one policy on one task with DP3's protocol, evaluating as it goes."""
    from mbabench.profiles import parse_overrides
    from mbabench.results import RunResult
    from mbabench.train import train_run

    folder = train_run(task, policy, seed, profile=profile, out=out, demos=demos, overrides=parse_overrides(set_),
                       resume=resume, device=device, progress=progress, logger=logger, demo_seed=demo_seed,
                       overwrite=overwrite)
    r = RunResult.read(folder)
    console.print(f"{r.task} {r.policy} seed {r.seed}{f' demo set {r.demo_seed}' if r.demo_seed else ''}: top-5 success {r.top5_success:.3f}, final {r.final_success:.3f} "
                  f"({r.n_evals} evaluations, {r.wall_time_s / 60:.1f} min) -> {folder}")


@app.command("policies")
def policies_cmd(
    profile: str = typer.Option("cpu", help="the profile whose sizes the parameter counts are for"),
    task: str = typer.Option("metaworld/drawer-open", help="the task whose action and state widths the policies are built for"),
) -> None:
    """List the built-in and installed policies (with their +MBA variants) and their parameter counts."""
    from mbabench.catalog import list_policies, policies_table

    rows, failures = list_policies(profile, task)
    console.print(policies_table(rows, profile, task))
    for line in failures:
        err_console.print(f"[yellow]refused:[/] {line}", highlight=False)


@app.command("eval")
def eval_cmd(
    run: RunOption,
    episodes: Optional[int] = typer.Option(None, help="episodes (default: the profile's eval.episodes)"),
    protocol: Optional[str] = typer.Option(None, help="mbabench (fixed seeds) or dp3 (DP3's unseeded protocol)"),
    device: DeviceOption = "auto",
    video: bool = typer.Option(False, "--video", help="write an MP4 of every episode to <run>/videos/eval_episode<k>.mp4"),
    set_: EvalSetOption = None,
) -> None:
    """Evaluate a run's latest checkpoint (EMA weights) and print its success rate."""
    from mbabench.evaluate import evaluate_run
    from mbabench.profiles import parse_overrides

    outcome = evaluate_run(run, episodes=episodes, protocol=protocol, device=device, video=video,
                           overrides=parse_overrides(set_))
    table = Table(title=f"{run}: success {outcome.success_rate:.3f} ({outcome.protocol} protocol, {outcome.eval_time_s:.0f} s)")
    for col in ("episode", "seed", "success", "return", "steps"):
        table.add_column(col)
    for e in outcome.episodes:
        table.add_row(str(e["episode"]), str(e["seed"]), f"{e['success']:.2f}", f"{e['return']:.1f}", str(e["steps"]))
    console.print(table)
    if outcome.motion:
        console.print(f"predicted vs actual object motion: {100 * outcome.motion_translation_error:.2f} cm, "
                      f"{outcome.motion_rotation_error_deg:.1f}° mean error over {len(outcome.motion)} chunks")
    _print(*(f"wrote {path}" for path in outcome.videos))


# ---------------------------------------------------------------- sweep and report
@app.command("sweep")
def sweep_cmd(
    suite: SuiteOption = None, tasks: TasksOption = None, group: GroupOption = None,
    policies: Optional[str] = typer.Option(None, help="dp, dp_mba, dp3, dp3_mba, plug-ins (`mbabench policies`) or "
                                           "package.module:NAME, comma-separated; all = the four built-ins (default)"),
    seeds: Optional[str] = typer.Option(None, help="comma-separated seeds or a range like 0-2 (default 0,1,2, the paper's)"),
    demo_seeds: Optional[str] = typer.Option(None, help="demo sets, as --seeds (default 0, as the paper); each its own store"),
    profile: Optional[str] = typer.Option(None, help="paper (the full protocol), cpu or smoke (default cpu, as for train)"),
    out: Optional[Path] = typer.Option(None, help="results folder of <suite>/<task>/<policy>/<profile>/seed<k>/ (default runs)"),
    study: Optional[str] = typer.Option(None, "--study", help="a named study (studies/NAME.yaml) or a study file: its grids, "
                                        "profile, overrides and folder; --tasks/--policies/--seeds/--demo-seeds keep a subset"),
    demos: DemosOption = Path("data"),
    executor: str = typer.Option("local", help="local (worker processes on this machine), ray or slurm (submitit)"),
    workers: int = typer.Option(1, help="local: runs in parallel (a GPU each when GPUs exist); slurm: jobs at once (the default, 1, puts no cap)"),
    retries: int = typer.Option(1, help="extra attempts for a run that fails, per invocation"),
    device: DeviceOption = "auto",
    address: Optional[str] = typer.Option(None, help="ray executor: cluster address ('auto' = the running cluster)"),
    cpus_per_run: float = typer.Option(1.0, help="ray and slurm executors: CPUs reserved per run"),
    gpus_per_run: Optional[float] = typer.Option(None, help="ray: GPUs per run (default 1 if the cluster has GPUs); "
                                                 "slurm: 0 or 1 (default 1 unless --device cpu)"),
    no_generate: bool = typer.Option(False, "--no-generate", help="do not generate missing demos; say which command would"),
    dry_run: bool = typer.Option(False, "--dry-run", help="print the plan and a time estimate; run nothing"),
    set_: SetOption = None, logger: LoggerOption = "none",
    slurm_partition: Optional[str] = typer.Option(None, help="slurm executor: the partition of every job"),
    slurm_account: Optional[str] = typer.Option(None, help="slurm executor: the account jobs are charged to"),
    slurm_time: int = typer.Option(24 * 60, help="slurm executor: minutes per job (a longer run checkpoints, is requeued)"),
    slurm_arg: Optional[list[str]] = typer.Option(None, "--slurm-arg", help="slurm executor: another sbatch option as "
                                                  "key=value, e.g. qos=high (repeatable)"),
    slurm_cluster: str = typer.Option("slurm", help="slurm executor: slurm, or submitit's local / debug on this machine"),
    slurm_gpu_type: Optional[str] = typer.Option(None, help="slurm executor: the GPU model each job asks for, as the "
                                                 "cluster names it (e.g. a100: --gpus-per-node=a100:1)"),
    slurm_warning: int = typer.Option(120, help="slurm executor: seconds before the time limit or a pre-emption that "
                                      "Slurm warns a job, which then checkpoints at its epoch's end (an epoch with an "
                                      "evaluation must fit)"),
    slurm_requeues: int = typer.Option(3, help="slurm executor: times a job that reaches its time limit is requeued "
                                       "(to resume from its checkpoint)"),
) -> None:
    """Run every (task, policy, seed) of the grid that is not done yet; re-run the same command to resume."""
    from mbabench import sweep
    from mbabench.profiles import parse_overrides
    from mbabench.sweep.slurm_executor import slurm_options

    sweep.check_sweep_args(executor=executor, workers=workers, retries=retries, device=device, cpus_per_run=cpus_per_run,
                           gpus_per_run=gpus_per_run, logger=logger)  # a dry run checks what the real one would
    overrides = parse_overrides(set_) or None
    slurm = slurm_options(executor, partition=slurm_partition, account=slurm_account, time_min=slurm_time, args=slurm_arg,
                          cluster=slurm_cluster, workers=workers, gpus_per_run=gpus_per_run, gpu_type=slurm_gpu_type,
                          warning_s=slurm_warning, requeues=slurm_requeues, device=device)
    grids, intro = sweep.sweep_grids(study=study, suite=suite, group=group, tasks=tasks, policies=policies, seeds=seeds,
                                     demo_seeds=demo_seeds, profile=profile, out=out, overrides=overrides)
    _print(*intro)
    if not grids:
        return
    plan = sweep.combined(grids)
    check_writable_dir(plan.out)  # a dry run checks what the real one would
    if dry_run:
        return _print(*sweep.dry_run(grids, demos, workers if executor == "local" else None))
    from mbabench.memory import workers_memory_warning

    if executor == "local" and (warning := workers_memory_warning({k.policy for k in plan.runs}, workers)):
        _print(f"[yellow]warning:[/] {warning}")
    outcome = sweep.run_grids(grids, executor=executor, demos=demos, generate=not no_generate, workers=workers,
                              retries=retries, device=device, address=address, cpus_per_run=cpus_per_run,
                              gpus_per_run=gpus_per_run, console=console, logger=logger, slurm=slurm)
    done, errors = sweep.outcome_lines(outcome, plan)
    _print(*done)
    for line in errors:
        err_console.print(line, highlight=False, soft_wrap=True)
    if outcome.failed:
        raise typer.Exit(EXIT_FAILED)
    if outcome.busy:  # nothing failed: the same command later finds them done or takes them over
        raise typer.Exit(EXIT_BUSY)


@app.command("report")
def report_cmd(
    results: Optional[Path] = typer.Option(None, help="the sweep's --out folder (default runs)"),
    fmt: str = typer.Option("latex", "--format", help="latex, markdown, csv or html (one page with the tables, curves "
                                                      "and rollout videos), or several comma-separated (latex,markdown)"),
    out: Optional[Path] = typer.Option(None, help="folder for the tables and figures (default <results>/report); "
                                       "with --from-summary, the Parquet files too"),
    profile: Optional[str] = typer.Option(None, help="the profile to report when the results hold several"),
    paper_only: bool = typer.Option(False, "--paper-only", help="render the paper's own tables from its per-task numbers"),
    no_paper: bool = typer.Option(False, "--no-paper", help="leave the paper's numbers and the deltas out"),
    study: Optional[str] = typer.Option(None, "--study", help="report a named study: its folder (unless --results) and "
                                        "profile; the captions say how many of its runs have finished"),
    from_summary: Optional[Path] = typer.Option(None, "--from-summary", help="re-make every table, statistic and figure "
                                                "from a summary.parquet (e.g. one committed in results/), no run folders; "
                                                "with --out, the Parquet files go there too (else beside the summary)"),
    pairs: Optional[str] = typer.Option(None, "--pairs", help="compare these pairs instead of each base with its +MBA "
                                        "variant: A:B[,C:D] (Δ = B − A), e.g. dp3:flow,flow:flow_mba"),
) -> None:
    """Aggregate finished runs (top-5, mean ± std, 95% CI) into the paper's tables, with the paper side by side,
    and compare each +MBA policy with its base (paired Δ, bootstrap CIs, wins/ties/losses, Wilcoxon)."""
    from mbabench import report
    from mbabench.report.console import check_options, console_lines
    from mbabench.tasks import split_commas

    check_options(results=results, from_summary=from_summary, paper_only=paper_only, no_paper=no_paper,
                  profile=profile, study=study, pairs=pairs)
    scope = None
    if study is not None:
        from mbabench.sweep.study import load_study

        scope = load_study(study).report_inputs(results, profile, from_summary, asked=study)
        results, profile = scope.results, scope.profile
    rep = report.build(None if paper_only else (results or Path(C.DEFAULT_OUT)), out, fmt=split_commas(fmt),
                       paper_only=paper_only, profile=profile, compare_paper=not no_paper, from_summary=from_summary,
                       pairs=None if pairs is None else report.parse_pairs(pairs), **(scope.build_args() if scope else {}))
    _print(*console_lines(rep, compare_paper=not no_paper, scope_line=scope.console_line if scope else ""))


# ---------------------------------------------------------------- entry point
RESUMABLE = ("train", "sweep", "train-expert", "generate-demos")  # verbs that continue where a killed run stopped
add_epilogs(app, bench_app)


def main() -> None:
    from mbabench.memory import limit_malloc_arenas

    limit_malloc_arenas()  # before any thread starts (mbabench.memory)
    run(app, resumable=RESUMABLE)  # the exit status of docs/exit-codes.md


if __name__ == "__main__":
    main()
