"""The `mbabench` command line: one short function per verb; the library does the work.

Every verb parses its options, calls one library function and renders the result with rich.
Library errors (`MbabenchError`) become a one-line message and exit code 2; `main` maps every outcome
to the exit status of docs/exit-codes.md.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import check_writable_dir, check_writable_file

# MuJoCo renders offscreen through EGL unless the user chose otherwise (docs/platform.md#mujoco-rendering-on-cpu).
os.environ.setdefault("MUJOCO_GL", "egl")

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Benchmark harness for Motion Before Action (MBA).")
bench_app = typer.Typer(no_args_is_help=True, help="Speed and memory benchmarks (ratios against a baseline in the same process).")
app.add_typer(bench_app, name="bench")
console = Console()
err_console = Console(stderr=True)


# ---------------------------------------------------------------- registry
@app.command("tasks")
def tasks_cmd(
    suite: Optional[str] = typer.Option(None, help="metaworld, adroit, dexart or all (comma-separated)"),
    group: Optional[str] = typer.Option(None, help="easy, medium, hard, very_hard, adroit, dexart (comma-separated)"),
) -> None:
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
    suite: Optional[str] = typer.Option(None, help="metaworld, adroit, dexart or all"),
    tasks: Optional[str] = typer.Option(None, help="comma-separated task ids (e.g. metaworld/hammer,adroit/door)"),
    group: Optional[str] = typer.Option(None, help="difficulty group filter (easy, medium, hard, very_hard, ...)"),
    episodes: Optional[int] = typer.Option(None, help="demos per task (default: the registry's num_demos)"),
    seed: int = typer.Option(0, help="base seed; episode k uses a seed derived from it; another seed than 0 makes "
                                     "another demo set, <suite>/<task>.demo<seed>.zarr (train --demo-seed)"),
    out: Path = typer.Option(Path("data"), help="folder for <suite>/<task>.zarr"),
    workers: int = typer.Option(1, help="tasks generated in parallel processes"),
    expert: Optional[Path] = typer.Option(None, help="an expert kind (e.g. adroit_scripted) or the learned experts' checkpoint folder (default data/experts; Adroit falls back to adroit_scripted without a VRL3 checkpoint)"),
    dexart_expert: str = typer.Option("auto", help="DexArt: ppo, scripted (privileged controller), or auto (PPO if a "
                                                   "checkpoint exists, else scripted)"),
    no_filter: bool = typer.Option(False, "--no-filter", help="keep every episode (skip the DP3 success filter; for tests)"),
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
    summary = generate(chosen, episodes=episodes, seed=seed, out=out, workers=workers, expert=expert,
                       filter_demos=not no_filter, force=force, console=console, dexart_expert=dexart_expert)
    console.print(summary)


@app.command("export-demos")
def export_demos_cmd(
    tasks: str = typer.Option(..., help="comma-separated task ids (e.g. metaworld/drawer-open,dexart/laptop)"),
    format_: str = typer.Option("lerobot", "--format", help="lerobot (a LeRobotDataset v3.0 per task)"),
    demos: Path = typer.Option(Path("data"), help="the demo stores <suite>/<task>.zarr"),
    out: Path = typer.Option(..., help="folder for <suite>/<task>/ (one dataset per task)"),
    fps: int = typer.Option(10, help="frame rate written into the dataset and its videos"),
    force: bool = typer.Option(False, help="write over datasets that already exist"),
) -> None:
    """Write demo stores as LeRobotDatasets (docs/lerobot.md)."""
    from mbabench.demos.lerobot import export_tasks
    from mbabench.tasks import select_tasks

    _check_format(format_)
    for path in export_tasks([t.id for t in select_tasks(tasks=tasks)], demos, out, fps=fps, force=force):
        console.print(f"wrote {path}", highlight=False)


@app.command("import-demos")
def import_demos_cmd(
    source: Path = typer.Option(..., "--from", help="a LeRobotDataset folder (meta/info.json, data/, videos/)"),
    task: str = typer.Option(..., help="the task the demos are of (e.g. metaworld/drawer-open): names the store"),
    format_: str = typer.Option("lerobot", "--format", help="lerobot (LeRobotDataset v3.x)"),
    policies: str = typer.Option("all", help="the policies the store must serve (dp, dp_mba, dp3, dp3_mba or all): a "
                                 "dataset lacking a feature one of them needs is refused"),
    out: Path = typer.Option(Path("data"), help="folder for <suite>/<task>.zarr"),
    force: bool = typer.Option(False, help="replace a complete store"),
) -> None:
    """Build a demo store from a LeRobotDataset (docs/lerobot.md)."""
    from mbabench.demos.lerobot import import_into
    from mbabench.policies import POLICIES
    from mbabench.tasks import get_task

    _check_format(format_)
    chosen = list(POLICIES) if policies == "all" else [p.strip() for p in policies.split(",") if p.strip()]
    console.print(f"wrote {import_into(source, get_task(task).id, out, chosen, force=force)}", highlight=False)


def _check_format(format_: str) -> None:
    if format_ != "lerobot":
        raise MbabenchError(f"unknown --format {format_!r}; valid: lerobot")


@bench_app.command("demos")
def bench_demos_cmd(
    tasks: str = typer.Option("metaworld/drawer-open,metaworld/pick-place,metaworld/assembly", help="comma-separated MetaWorld task ids"),
    steps: int = typer.Option(200, help="env steps timed per task and mode"),
    baseline_steps: int = typer.Option(50, help="env steps timed for the (slow) default-render baseline"),
) -> None:
    """MetaWorld env steps/s on one core: no cameras, tuned rendering, MuJoCo's default rendering."""
    from mbabench.bench.demos import bench_demos, bench_table, pin_one_core
    from mbabench.tasks import select_tasks

    chosen = select_tasks(tasks=tasks)
    if any(t.suite != "metaworld" for t in chosen):
        raise MbabenchError("bench demos measures MetaWorld tasks only")
    if steps <= 0 or baseline_steps <= 0:
        raise MbabenchError("--steps and --baseline-steps must be positive")
    core = pin_one_core()
    console.print(bench_table(bench_demos(chosen, steps=steps, baseline_steps=baseline_steps), core))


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
    ckpt = train_expert(spec, out=out, profile=profile, overrides=overrides, device=device, resume=resume, demos=demos)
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
    check_writable_file(out) if out is not None else check_writable_dir(Path("results/experts") / spec.suite / spec.name)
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
    policy: str = typer.Option(..., help="dp, dp_mba, dp3, dp3_mba, an installed plug-in (`mbabench policies`) or "
                                         "package.module:NAME"),
    seed: int = typer.Option(0, help="training seed (DP3: 0, 1, 2)"),
    demo_seed: int = typer.Option(0, help="the demo set: the store `generate-demos --seed` made (0: <suite>/<task>.zarr, "
                                          "k: <suite>/<task>.demo<k>.zarr)"),
    profile: str = typer.Option("cpu", help="paper (the full protocol), cpu or smoke"),
    out: Path = typer.Option(Path("runs"), help="runs folder; the run goes to <out>/<suite>/<task>/<policy>/<profile>/seed<k> "
                                                "(seed<k>-demo<d> on demo set d)"),
    demos: Path = typer.Option(Path("data"), help="demo folder holding <suite>/<task>.zarr"),
    set_: Optional[list[str]] = typer.Option(None, "--set", help="override a profile field, e.g. --set training.num_epochs=3 (repeatable)"),
    resume: bool = typer.Option(True, help="continue from the run's checkpoint; --no-resume discards an unfinished "
                                           "run's progress and starts over"),
    overwrite: bool = typer.Option(False, "--overwrite", help="with --no-resume: also discard a finished run (its "
                                   "result.json, logs and checkpoint), once the new run's settings and demos are checked"),
    device: str = typer.Option("auto", help="auto, cpu or cuda[:k]"),
    progress: bool = typer.Option(True, help="show a progress bar"),
    logger: str = typer.Option("none", help="also log to an experiment tracker: none, tensorboard or wandb (offline "
                                            "without an account); the Parquet logs stay the source of truth"),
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
    from mbabench.catalog import list_policies

    rows, failures = list_policies(profile, task)
    table = Table(title=f"policies ({profile} profile, sized for {task})")
    for col in ("policy", "parameters", "package", "version", "description"):
        table.add_column(col, justify="right" if col == "parameters" else "left")
    for r in rows:
        table.add_row(r["policy"], f"{r['parameters']:,}", r["package"], r["version"], r["description"])
    console.print(table)
    for line in failures:
        err_console.print(f"[yellow]refused:[/] {line}", highlight=False)


@app.command("eval")
def eval_cmd(
    run: Path = typer.Option(..., help="a run folder (holding config.json and checkpoint.pt)"),
    episodes: Optional[int] = typer.Option(None, help="episodes (default: the profile's eval.episodes)"),
    protocol: Optional[str] = typer.Option(None, help="mbabench (fixed seeds) or dp3 (DP3's unseeded protocol)"),
    device: str = typer.Option("auto", help="auto, cpu or cuda[:k]"),
    video: bool = typer.Option(False, "--video", help="write an MP4 of every episode to <run>/videos/eval_episode<k>.mp4"),
    set_: Optional[list[str]] = typer.Option(None, "--set", help="override an evaluation field, e.g. --set eval.protocol=dp3 (repeatable)"),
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
    for path in outcome.videos:
        console.print(f"wrote {path}", highlight=False)


@bench_app.command("policy")
def bench_policy_cmd(
    device: str = typer.Option("auto", help="auto, cpu or cuda[:k]"),
    config: str = typer.Option("cpu", help="architecture sizes of this profile: paper or cpu (or smoke)"),
    task: str = typer.Option("metaworld/hammer", help="task whose observation/action shapes are used"),
    batch: Optional[int] = typer.Option(None, help="training batch size (default: the profile's)"),
    repeats: int = typer.Option(5, help="timed repetitions (median reported)"),
    out: Optional[Path] = typer.Option(None, help="JSON output (default runs/bench/policy_<config>_<device>.json)"),
    set_: Optional[list[str]] = typer.Option(None, "--set", help="profile override field=value (e.g. training.precision=fp32)"),
) -> None:
    """Per-chunk inference latency, training step time and peak memory of dp, dp_mba, dp3, dp3_mba:
    the plain fp32 eager path and the fast path side by side."""
    from mbabench.bench.policy import bench_policy
    from mbabench.io import write_json
    from mbabench.profiles import parse_overrides

    check_writable_file(out) if out is not None else check_writable_dir(Path("runs/bench"))
    res = bench_policy(device=device, config=config, task=task, batch_size=batch, repeats=repeats,
                       overrides=parse_overrides(set_))
    r0 = res["rows"][0]
    table = Table(title=f"bench policy ({config} config, {res['device_name']}, {res['torch_threads']} threads): "
                        f"plain fp32 eager vs fast ({r0['precision']}{', compiled' if r0['compile'] else ''})")
    for col in ("policy", "params", "denoise steps", "infer ms/chunk plain", "fast", "ratio",
                f"train ms/step (B={r0['train_batch']}) plain", "fast", "ratio", "peak MB plain", "fast"):
        table.add_column(col)
    for r in res["rows"]:
        table.add_row(r["policy"], f"{r['parameters'] / 1e6:.2f}M", str(r["denoising_steps"]),
                      f"{r['infer_ms_plain']:.1f}", f"{r['infer_ms_fast']:.1f}", f"{r['infer_speedup']:.2f}x",
                      f"{r['train_step_ms_plain']:.0f}", f"{r['train_step_ms_fast']:.0f}", f"{r['train_speedup']:.2f}x",
                      f"{r['peak_memory_mb_plain']:.0f}", f"{r['peak_memory_mb_fast']:.0f}")
    console.print(table)
    for k, v in res["ratios"].items():
        console.print(f"{k}: {v:.2f}x")
    console.print(f"paper (DP, excluding the backbone): {res['paper']['dp_mba_ms']} / {res['paper']['dp_ms']} ms = {res['paper']['ratio']:.2f}x")
    path = out or Path("runs/bench") / f"policy_{config}_{res['device'].replace(':', '')}.json"
    write_json(path, res)
    console.print(f"written: {path}")


@bench_app.command("train")
def bench_train_cmd(
    task: str = typer.Option("metaworld/drawer-open", help="task of the short runs (its demos must exist)"),
    policies: str = typer.Option("dp3,dp3_mba,dp,dp_mba", help="comma-separated policy ids"),
    profile: str = typer.Option("cpu", help="profile of the runs"),
    steps: int = typer.Option(10, help="training steps per run"),
    episodes: int = typer.Option(2, help="episodes of the one evaluation"),
    demos: Path = typer.Option(Path("data"), help="demo stores"),
    device: str = typer.Option("auto", help="auto, cpu or cuda[:k]"),
    set_: Optional[list[str]] = typer.Option(None, "--set", help="profile override field=value"),
    out: Optional[Path] = typer.Option(None, help="JSON output (default runs/bench/train_<profile>.json)"),
) -> None:
    """Whole short runs (N steps + one evaluation), plain fp32 eager path vs the fast path, timed end to end."""
    from mbabench.bench.train import bench_train
    from mbabench.io import write_json
    from mbabench.profiles import parse_overrides
    from mbabench.sweep.plan import parse_policies

    check_writable_file(out or Path("runs/bench") / f"train_{profile}.json")
    res = bench_train(task, tuple(parse_policies(policies)), profile, steps, episodes, demos, device,
                      parse_overrides(set_))
    table = Table(title=f"bench train ({task}, {profile} profile, {steps} steps + {episodes} episodes)")
    for col in ("policy", "wall s plain", "fast", "ratio", "s/step plain", "fast", "eval s plain", "fast", "peak RSS GB plain", "fast"):
        table.add_column(col)
    for r in res["rows"]:
        table.add_row(r["policy"], f"{r['wall_s_plain']:.1f}", f"{r['wall_s_fast']:.1f}", f"{r['wall_s_speedup']:.2f}x",
                      f"{r['s_per_step_plain']:.2f}", f"{r['s_per_step_fast']:.2f}", f"{r['eval_s_plain']:.1f}", f"{r['eval_s_fast']:.1f}",
                      f"{r['peak_rss_mb_plain'] / 1024:.2f}", f"{r['peak_rss_mb_fast'] / 1024:.2f}")
    console.print(table)
    path = out or Path("runs/bench") / f"train_{profile}.json"
    write_json(path, res)
    console.print(f"written: {path}")


@bench_app.command("eval")
def bench_eval_cmd(
    run: Path = typer.Option(..., help="a run folder with a checkpoint"),
    episodes: int = typer.Option(20, help="episodes (seeds seed_base + k)"),
    modes: str = typer.Option("batched,sequential,async", help="comma-separated: batched, every_frame, sequential, async"),
    device: str = typer.Option("auto", help="auto, cpu or cuda[:k]"),
    out: Optional[Path] = typer.Option(None, help="JSON output (default runs/bench/eval.json)"),
) -> None:
    """One checkpoint, the same episodes: batched vs one after another (DP3) vs async envs; wall times and scores."""
    from mbabench.bench.eval import bench_eval
    from mbabench.io import write_json
    from mbabench.tasks import split_commas

    check_writable_file(out or Path("runs/bench") / "eval.json")
    res = bench_eval(run, episodes, tuple(split_commas(modes)), device)
    table = Table(title=f"bench eval ({res['task']} {res['policy']}, {episodes} episodes)")
    for col in ("mode", "wall s", "vs batched", "success", "same episodes as batched", "max |Δ return|"):
        table.add_column(col)
    for mode, r in res["modes"].items():
        table.add_row(mode, f"{r['wall_s']:.1f}", f"{r.get('wall_vs_batched', float('nan')):.2f}x", f"{r['success_rate']:.0%}",
                      str(r.get("same_episodes_as_batched", "")), f"{r.get('max_return_diff_vs_batched', float('nan')):.3g}")
    console.print(table)
    path = out or Path("runs/bench") / "eval.json"
    write_json(path, res)
    console.print(f"written: {path}")


# ---------------------------------------------------------------- sweep and report
@app.command("sweep")
def sweep_cmd(
    suite: Optional[str] = typer.Option(None, help="metaworld, adroit, dexart or all (comma-separated)"),
    tasks: Optional[str] = typer.Option(None, help="comma-separated task ids (e.g. metaworld/hammer,adroit/door)"),
    group: Optional[str] = typer.Option(None, help="easy, medium, hard, very_hard, adroit, dexart (comma-separated)"),
    policies: Optional[str] = typer.Option(None, help="dp, dp_mba, dp3, dp3_mba, installed plug-ins (`mbabench policies`) "
                                           "or package.module:NAME, comma-separated; all = the four built-ins (default)"),
    seeds: Optional[str] = typer.Option(None, help="comma-separated seeds or a range like 0-2 (default 0,1,2, the paper's)"),
    demo_seeds: Optional[str] = typer.Option(None, help="demo sets, as --seeds (default 0: one demo set per task, as the "
                                             "paper); each generates its own store"),
    profile: Optional[str] = typer.Option(None, help="paper (the full protocol), cpu or smoke (default cpu, as for train)"),
    out: Optional[Path] = typer.Option(None, help="results folder: <suite>/<task>/<policy>/<profile>/seed<k>/ (default runs, git-ignored)"),
    study: Optional[str] = typer.Option(None, "--study", help="a named study (studies/NAME.yaml) or a study file: its grids, "
                                        "profile, overrides and folder; --tasks/--policies/--seeds/--demo-seeds then keep a subset"),
    demos: Path = typer.Option(Path("data"), help="demo stores <suite>/<task>.zarr (generated here when missing)"),
    executor: str = typer.Option("local", help="local (worker processes on this machine), ray or slurm (submitit)"),
    workers: int = typer.Option(1, help="local executor: runs in parallel (one GPU each when GPUs exist); slurm: jobs "
                                "running at once (default: as many as Slurm allows)"),
    retries: int = typer.Option(1, help="extra attempts for a run that fails, per invocation"),
    device: str = typer.Option("auto", help="auto, cpu, cuda or cuda:k (passed to every run; auto and cuda give each "
                               "local worker its own GPU)"),
    address: Optional[str] = typer.Option(None, help="ray executor: cluster address ('auto' = the running cluster)"),
    cpus_per_run: float = typer.Option(1.0, help="ray and slurm executors: CPUs reserved per run"),
    gpus_per_run: Optional[float] = typer.Option(None, help="ray executor: GPUs per run (default 1 if the cluster has GPUs); "
                                                 "slurm: 0 or 1 (default 1 unless --device cpu)"),
    no_generate: bool = typer.Option(False, "--no-generate", help="do not generate missing demos; say which command would"),
    dry_run: bool = typer.Option(False, "--dry-run", help="print the plan and a time estimate; run nothing"),
    set_: Optional[list[str]] = typer.Option(None, "--set", help="profile override for every run, e.g. training.num_epochs=3 (repeatable)"),
    logger: str = typer.Option("none", help="every run also logs to: none, tensorboard or wandb (offline without an account)"),
    slurm_partition: Optional[str] = typer.Option(None, help="slurm executor: the partition of every job"),
    slurm_account: Optional[str] = typer.Option(None, help="slurm executor: the account jobs are charged to"),
    slurm_time: int = typer.Option(24 * 60, help="slurm executor: time limit per job in minutes (a longer run checkpoints "
                                   "and is requeued)"),
    slurm_arg: Optional[list[str]] = typer.Option(None, "--slurm-arg", help="slurm executor: any other sbatch option as "
                                                  "key=value, e.g. qos=high (repeatable)"),
    slurm_cluster: str = typer.Option("slurm", help="slurm executor: slurm, or submitit's stand-ins local / debug to try "
                                      "a sweep on this machine"),
) -> None:
    """Run every (task, policy, seed) of the grid that is not done yet; re-run the same command to resume."""
    from mbabench.profiles import parse_overrides
    from mbabench.sweep import Plan, check_settings, check_sweep_args, estimate, make_plan, missing_demos, run_grids

    check_sweep_args(executor=executor, workers=workers, retries=retries, device=device, cpus_per_run=cpus_per_run,
                     gpus_per_run=gpus_per_run, logger=logger)  # a dry run checks what the real one would
    overrides = parse_overrides(set_) or None
    slurm = _slurm_options(executor, slurm_partition, slurm_account, slurm_time, slurm_arg, slurm_cluster, workers,
                           gpus_per_run)
    if study is not None:
        from mbabench.sweep.study import load_study

        if suite is not None or group is not None or profile is not None:
            raise MbabenchError("--study fixes the tasks and the profile: use --tasks/--policies/--seeds to run a subset, "
                                "not --suite/--group/--profile")
        st = load_study(study)
        grids, reused = st.pending_plans(out=out, tasks=tasks, policies=policies, seeds=seeds, demo_seeds=demo_seeds,
                                         extra_overrides=overrides)
        console.print(f"study {st.name} ({st.path}): {len(grids)} grid(s), profile {st.profile}"
                      + (f"; {reused} finished run(s) taken from {', '.join(map(str, st.summaries(out)))}" if reused else ""),
                      highlight=False)
        if not grids:
            console.print(f"every selected run of study {st.name} is finished", highlight=False)
            return
    else:
        grids = [(make_plan(suite=suite, group=group, tasks=tasks, policies=policies, seeds=seeds, demo_seeds=demo_seeds,
                            profile=profile or "cpu", out=out or Path(C.DEFAULT_OUT), overrides=overrides), overrides)]
    first = grids[0][0]
    plan = Plan(runs=tuple(k for p, _ in grids for k in p.runs),
                tasks=tuple({t.id: t for p, _ in grids for t in p.tasks}.values()), out=first.out)
    check_writable_dir(plan.out)  # a dry run checks what the real one would
    if dry_run:
        from mbabench.sweep.progress import plan_progress

        for p, o in grids:  # what the real sweep would refuse
            check_settings(p, o)

        progress = plan_progress(plan.runs, plan.out)  # read once: the table and the estimate both use it
        _print_plan(plan, progress, estimate(plan, workers=workers if executor == "local" else 1, progress=progress),
                    missing_demos(plan, demos), demos, workers if executor == "local" else None)
        return
    if executor == "local":
        from mbabench.memory import workers_memory_warning

        warning = workers_memory_warning({k.policy for k in plan.runs}, workers)
        if warning:
            console.print(f"[yellow]warning:[/] {warning}", highlight=False)
    outcome = run_grids(grids, executor=executor, demos=demos, generate=not no_generate, workers=workers,
                        retries=retries, device=device, address=address, cpus_per_run=cpus_per_run,
                        gpus_per_run=gpus_per_run, console=console, logger=logger, slurm=slurm)
    console.print(f"{len(outcome.done) + len(outcome.ran)}/{len(plan)} runs done "
                  f"({len(outcome.ran)} by this invocation), {len(outcome.failed)} failed, results in {plan.out}")
    from rich.markup import escape

    for key, error in outcome.failed.items():
        err_console.print(f"[red]failed[/] {key}: {escape(error)}  (log: {plan.folder(key) / 'worker.log'})", highlight=False)
    if outcome.busy:
        err_console.print(f"{len(outcome.busy)} run(s) are owned by another live sweep; run this command again later")
    if not outcome.ok:
        raise typer.Exit(1)


def _slurm_options(executor, partition, account, time_min, args, cluster, workers, gpus_per_run):
    """The Slurm executor's job settings, checked (None for the other executors)."""
    if executor != "slurm":
        return None
    from mbabench.sweep.slurm_executor import SlurmOptions, check_slurm_options, parse_slurm_args

    options = SlurmOptions(partition=partition, account=account, time_min=time_min, extra=parse_slurm_args(args),
                           cluster=cluster, array_parallelism=workers if workers > 1 else None)
    check_slurm_options(options, gpus_per_run)
    return options


def _print_plan(plan, progress, est, missing, demos: Path, workers) -> None:
    import collections

    todo = sum(p.status != "done" for p in progress)
    table = Table(title=f"{len(plan)} runs planned, {todo} to do, under {plan.out}")
    demo_sets = any(p.key.demo_seed for p in progress)  # the column only when a run is on another demo set than 0
    for col in ("task", "policies", "seeds", *(("demo seeds",) if demo_sets else ()), "done", "running", "to do"):
        table.add_column(col)
    by_task = collections.defaultdict(list)
    for p in progress:
        by_task[p.key.task].append(p)
    for task, rows in by_task.items():
        demo_col = (",".join(str(s) for s in sorted({p.key.demo_seed for p in rows})),) if demo_sets else ()
        table.add_row(task, ",".join(dict.fromkeys(p.key.policy for p in rows)),
                      ",".join(str(s) for s in dict.fromkeys(p.key.seed for p in rows)), *demo_col,
                      str(sum(p.status == "done" for p in rows)), str(sum(p.status == "running" for p in rows)),
                      str(sum(p.status != "done" for p in rows)))
    console.print(table)
    started = [p for p in progress if p.status in ("running", "interrupted", "failed")]
    if started:
        # The runs a user asks about between sittings: where each stands and what re-running does to it.
        runs = Table(title="started, not done")
        for col in ("run", "state", "epochs", "last evaluation"):
            runs.add_column(col)
        for p in started:
            state = {"running": f"running ({p.owner})", "interrupted": "interrupted: resumes from its checkpoint",
                     "failed": f"failed: {p.error}"}[p.status]
            epochs = f"{p.epochs_done}/{p.num_epochs}" if p.num_epochs else str(p.epochs_done)
            last = f"{p.last_eval[1]:.0%} at epoch {p.last_eval[0]}" if p.last_eval else "-"
            runs.add_row(str(p.key), state, epochs, last)
        console.print(runs)
    if est.wall_seconds is None:
        console.print(f"time estimate: unknown ({est.basis}); run one task first to measure it", highlight=False)
    else:
        slots = f" on {workers} worker(s)" if workers else " (ray, slurm: divide by the runs the cluster holds at once)"
        # Other sweeps (another core, another machine on shared storage) may be running the plan's runs:
        # the time left at that many runs at a time is what their user asks for.
        in_flight = sum(p.status == "running" for p in progress)
        also = (f"; {est.wall_at(in_flight) / 3600:.2f} h at the {in_flight} runs in flight now"
                if in_flight > 1 and in_flight != workers else "")
        console.print(f"time estimate: {est.wall_seconds / 3600:.2f} h{slots}{also}, "
                      f"{(est.seconds_per_run or 0) / 60:.1f} min per run ({est.basis})", highlight=False)
    if missing:
        from mbabench.sweep import generate_command

        console.print(f"demos missing for {len(missing)} store(s): generated first, or run "
                      f"`{generate_command(missing, demos)}`", highlight=False)


@app.command("report")
def report_cmd(
    results: Optional[Path] = typer.Option(None, help="the sweep's --out folder (default runs)"),
    fmt: str = typer.Option("latex", "--format", help="latex, markdown, csv or html (one self-contained page with the "
                                                      "tables, learning curves and rollout videos), or several "
                                                      "comma-separated (latex,markdown)"),
    out: Optional[Path] = typer.Option(None, help="folder for the tables and figures (default <results>/report)"),
    profile: Optional[str] = typer.Option(None, help="the profile to report when the results hold several"),
    paper_only: bool = typer.Option(False, "--paper-only", help="render the paper's own tables from its per-task numbers"),
    no_paper: bool = typer.Option(False, "--no-paper", help="leave the paper's numbers and the deltas out"),
    study: Optional[str] = typer.Option(None, "--study", help="report a named study: its folder (unless --results) "
                                        "and profile; the captions say how many of its runs have finished"),
    from_summary: Optional[Path] = typer.Option(None, "--from-summary", help="re-make every table, statistic and "
                                                "figure from a summary.parquet (e.g. the one committed in results/), "
                                                "without the run folders"),
    pairs: Optional[str] = typer.Option(None, "--pairs", help="compare these pairs instead of each base with its +MBA "
                                        "variant: A:B[,C:D] (Δ = B − A), e.g. dp3:flow,flow:flow_mba"),
) -> None:
    """Aggregate finished runs (top-5, mean ± std, 95% CI) into the paper's tables, with the paper side by side,
    and compare each +MBA policy with its base (paired Δ, bootstrap CIs, wins/ties/losses, Wilcoxon)."""
    from mbabench import report

    if from_summary is not None and (paper_only or results is not None):
        raise MbabenchError("--from-summary replaces --results and the run folders: drop --results / --paper-only")
    if paper_only and (no_paper or profile is not None or results is not None):
        raise MbabenchError("--paper-only renders the paper's numbers alone: drop --no-paper / --profile / --results")
    extra_summaries: list[Path] = []
    task_sets: dict[str, list[str]] = {}
    if study is not None:
        from mbabench.sweep.study import load_study

        if paper_only:
            raise MbabenchError("--study reports the study's runs: drop --paper-only")
        st = load_study(study)
        task_sets = st.task_sets()
        if profile is not None and profile != st.profile:
            raise MbabenchError(f"study {st.name!r} is profile {st.profile!r}, not {profile!r}")
        # --results: the study's run folders moved elsewhere (as `sweep --study --out`)
        results, profile = results if results is not None else st.out, st.profile
        from mbabench.results import is_done

        study_runs = st.runs()
        if from_summary is not None:  # the runs the summary holds
            from mbabench.report import read_summary
            from mbabench.results import RunKey

            held = {RunKey(r.task, r.policy, r.profile, int(r.seed), int(r.demo_seed))
                    for r in read_summary(from_summary, profile).itertuples()}
            finished = sum(k in held for k in study_runs)
        else:  # run folders here, and the runs of the summaries the study reuses (its own committed one included)
            reused = st.reused(results)
            extra_summaries = sorted(set(reused.values()), key=str)
            finished = sum(is_done(k.folder(results)) or k in reused for k in study_runs)
        scope = (f"study {st.name}, all {finished} runs" if finished == len(study_runs)
                 else f"study {st.name}: INTERIM, {finished} of its {len(study_runs)} runs finished")
    else:
        scope = ""
    from mbabench.tasks import split_commas

    formats = split_commas(fmt) or [fmt]
    for f in formats:
        if f not in report.FORMATS:
            raise MbabenchError(f"unknown format {f!r}; valid: {', '.join(report.FORMATS)}")
    # one build for every format: the runs are read, and the Parquet files and figures written, once
    if pairs is not None and paper_only:
        raise MbabenchError("--pairs compares runs of ours: drop --paper-only")
    rep = report.build(None if paper_only else (results or Path(C.DEFAULT_OUT)), out, fmt=formats, paper_only=paper_only,
                       profile=profile, compare_paper=not no_paper, scope=scope, from_summary=from_summary,
                       extra_summaries=extra_summaries, task_sets=task_sets,
                       only_runs={(k.task, k.policy, k.profile, k.seed, k.demo_seed) for k in study_runs} if study is not None else None,
                       pairs=None if pairs is None else report.parse_pairs(pairs))
    files = rep.files
    if rep.aggregate is not None:
        _print_results(rep.aggregate, None if no_paper else report.paper_aggregate(like=rep.summary),
                       report.protocol_note(rep.summary["protocol"]))
        from mbabench.report.tables import suite_version_note

        if mixed := suite_version_note(rep.summary):
            console.print(f"[yellow]{mixed}[/]", highlight=False)
        if rep.missing:
            console.print(f"[yellow]{rep.missing} run(s) of the task x policy x seed grid are not finished[/]")
        total = rep.compute.iloc[-1]  # the "all" row
        console.print(f"compute: {total['hours']:.2f} h of run time over {total['runs']} finished run(s), on "
                      f"{total['hardware']} (per policy: the report's compute table)", highlight=False)
    if rep.paired_summary is not None:
        _print_paired(rep.paired_summary)
    if scope:
        console.print(scope + ("" if "INTERIM" not in scope else
                               f" (`mbabench sweep --study {study} --dry-run` shows the others)"), highlight=False)
    for line in rep.unpaired:
        console.print(f"[yellow]not paired (different evaluation episodes):[/] {line}", highlight=False)
    for line in rep.floor:
        console.print(f"[yellow]at the floor (neither policy above its untrained, epoch-0 score; its Δ says little):[/] "
                      f"{line}", highlight=False)
    for path in files:
        console.print(f"wrote {path}", highlight=False)


def _print_paired(rows) -> None:
    from mbabench.report.paired import SAME_TASKS, pair_name
    from mbabench.report.tables import delta_text, format_p  # the files' half-up rounding: console and tables agree

    from mbabench.report.paired import is_mba_pairing

    lead = "+MBA − base" if is_mba_pairing(zip(rows["base"], rows["mba"])) else "second − first policy of each pair"
    table = Table(title=f"{lead} over tasks (points): mean Δ [95% bootstrap CI], wins / ties / losses, Wilcoxon")
    for col in ("pair", "source", "tasks", "mean Δ [95% CI]", "W/T/L (Δ≠0)", "W/T/L (|Δ|≤tie)", "Wilcoxon p (n)"):
        table.add_column(col, justify="left" if col in ("pair", "source") else "right")
    for r in rows.to_dict("records"):
        source = r["source"] + (" (our tasks)" if r["scope"] == SAME_TASKS else "")
        table.add_row(pair_name(r["base"], r["mba"]), source, str(r["n_tasks"]),
                      delta_text(r["delta_mean"], r["ci95_low"], r["ci95_high"]),
                      f"{r['wins']}/{r['ties']}/{r['losses']}",
                      f"{r['wins_tol']}/{r['ties_tol']}/{r['losses_tol']} (tie ≤ {r['tie_points']:g})",
                      "—" if r["wilcoxon_p"] != r["wilcoxon_p"] else f"{format_p(r['wilcoxon_p'])} (n={r['wilcoxon_n']})")
    console.print(table)


def _print_results(agg, paper, protocol: str = "") -> None:
    from mbabench.report.aggregation import TOP_K, method_name, policy_order
    from mbabench.report.tables import format_number  # one rounding (half-up) in the console and the files

    table = Table(title="top-5 success (%), mean ± std over seeds" + (f"; {protocol}" if protocol else ""))
    table.add_column("task / group")
    shown = policy_order(agg["policy"])
    for p in shown:
        table.add_column(method_name(p), justify="right")
    ref = {(r["key"], r["policy"]): r for r in paper.to_dict("records")} if paper is not None else {}
    rows = agg[(agg["level"] == "task") | (agg["n_tasks"] > 0)]
    for key in dict.fromkeys(rows["key"]):
        group = rows[rows["key"] == key].iloc[0]
        is_group = group["level"] != "task"
        label = f"{key} (mean over tasks)" if is_group else key
        cells = []
        for p in shown:
            r = rows[(rows["key"] == key) & (rows["policy"] == p)]
            if r.empty:
                cells.append("—")
                continue
            r = r.iloc[0]
            text = (format_number(r["mean"], 1) + ("" if r["std"] != r["std"] else f" ± {format_number(r['std'], 1)}")
                    + f" (n={r['n_seeds']})")
            if is_group:  # each policy may have finished a different number of the group's tasks
                text += f" [{r['n_tasks']}/{r['n_tasks_expected']} tasks]"
            if r.get("min_evals", TOP_K) < TOP_K:  # a top-5 of fewer evaluations
                text += f" \\[top-{TOP_K} of {int(r['min_evals'])}]"  # rich reads "\\[" as a bracket, "[top-5 of 1]" as markup
            if (key, p) in ref:
                text += f" · paper {format_number(ref[key, p]['mean'], 1)}"
            cells.append(text)
        table.add_row(label, *cells)
    console.print(table)


# ---------------------------------------------------------------- entry point
# The exit status a script can trust (docs/exit-codes.md).
EXIT_DONE, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_EPILOG = ("Exit status: 0 done; 1 the work failed (sweep: a run failed or is held by another sweep); "
               "2 bad input; 130 interrupted (docs/exit-codes.md).")
RESUMABLE = ("train", "sweep", "train-expert", "generate-demos")  # verbs that continue where a killed run stopped
for _info in (*app.registered_commands, *bench_app.registered_commands):
    _info.epilog = _info.epilog or EXIT_EPILOG


def _interrupted(argv: list[str]) -> None:
    """Ctrl-C: one line saying what to do next, and 130 (128 + SIGINT, as shells report it)."""
    verb = next((a for a in argv if not a.startswith("-")), "")
    hint = ("run the same command again to continue from its last checkpoint" if verb in RESUMABLE
            else "nothing was finished; run the same command again")
    err_console.print(f"[bold red]interrupted:[/] {hint}", highlight=False, soft_wrap=True)
    sys.exit(EXIT_INTERRUPTED)


def main() -> None:
    from mbabench.memory import limit_malloc_arenas

    limit_malloc_arenas()  # before any thread starts (mbabench.memory)
    try:
        # standalone_mode=False: errors reach the handlers below, and typer *returns* the exit code of a
        # `typer.Exit` (sweep's failed runs) and of a Ctrl-C inside a verb (130) instead of exiting.
        code = app(standalone_mode=False)
    except MbabenchError as e:
        from rich.markup import escape

        from mbabench.errors import RunFailed

        # escape: a message like "pip install 'mbabench[ray]'" must not be read as rich markup.
        err_console.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False, soft_wrap=True)
        sys.exit(EXIT_FAILED if isinstance(e, RunFailed) else EXIT_BAD_INPUT)
    except typer.Exit as e:
        code = e.exit_code
    except (typer.Abort, KeyboardInterrupt):
        _interrupted(sys.argv[1:])
    except Exception as e:
        # Usage errors (bad option, missing argument) from the click that typer vendors: one line too,
        # pointing at the verb's --help instead of printing click's three-line usage block.
        if hasattr(e, "format_message") and hasattr(e, "exit_code"):
            from rich.markup import escape

            if not e.format_message():  # a bare `mbabench` or `mbabench bench`: the help was the message
                sys.exit(EXIT_BAD_INPUT)

            ctx, names = getattr(e, "ctx", None), []
            c = ctx
            while c is not None and c.parent is not None:  # the verb's path below the program, however it was run
                names.append(c.info_name)
                c = c.parent
            verb = " ".join(["mbabench", *reversed(names)])
            what = "verbs" if ctx is None or hasattr(ctx.command, "commands") else "options"
            err_console.print(f"[bold red]error:[/] {escape(e.format_message())} (`{escape(verb)} --help` lists the {what})",
                              highlight=False, soft_wrap=True)
            sys.exit(EXIT_BAD_INPUT)
        raise
    if code == EXIT_INTERRUPTED:
        _interrupted(sys.argv[1:])
    if isinstance(code, int) and code != EXIT_DONE:
        sys.exit(code)


if __name__ == "__main__":
    main()
