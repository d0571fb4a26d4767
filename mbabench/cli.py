"""The `mbabench` command line: one short function per verb; the library does the work.

Every verb parses its options, calls one library function and renders the result with rich.
Library errors (`MbabenchError`) become a one-line message and exit code 2.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from mbabench.errors import MbabenchError

# MuJoCo renders offscreen through EGL unless the user chose otherwise (docs/probe.md §2).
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
    seed: int = typer.Option(0, help="base seed; episode k uses a seed derived from it"),
    out: Path = typer.Option(Path("data"), help="folder for <suite>/<task>.zarr"),
    workers: int = typer.Option(1, help="tasks generated in parallel processes"),
    expert: Optional[Path] = typer.Option(None, help="expert checkpoint folder (learned experts; default data/experts)"),
    no_filter: bool = typer.Option(False, "--no-filter", help="keep every episode (skip the DP3 success filter; for tests)"),
    force: bool = typer.Option(False, help="regenerate stores that are already complete"),
) -> None:
    """Run the expert agents and store demos (with object poses) in DP3's zarr layout."""
    from mbabench.demos.generate import generate
    from mbabench.tasks import select_tasks

    if suite is None and tasks is None:
        raise MbabenchError("give --suite or --tasks (e.g. --suite metaworld)")
    chosen = select_tasks(suite=suite, group=group, tasks=tasks)
    summary = generate(chosen, episodes=episodes, seed=seed, out=out, workers=workers, expert=expert,
                       filter_demos=not no_filter, force=force, console=console)
    console.print(summary)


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
    frames: Optional[int] = typer.Option(None, help="VRL3 (Adroit): environment frames to train for"),
    timesteps: Optional[int] = typer.Option(None, help="PPO (DexArt): environment timesteps to train for"),
    out: Path = typer.Option(Path("data/experts"), help="folder for <suite>/<task>/ expert checkpoints"),
    device: str = typer.Option("auto", help="auto, cpu or cuda"),
    resume: bool = typer.Option(True, help="continue from the latest checkpoint if one exists"),
    encoder: Optional[Path] = typer.Option(None, help="VRL3: pretrained encoder weights (stage 1); default from scratch"),
    demos: Optional[Path] = typer.Option(None, help="VRL3: DAPG-style demos (.npz) for the offline stage 2"),
) -> None:
    """Train the learned expert of an Adroit (VRL3) or DexArt (PPO) task."""
    from mbabench.experts import train_expert
    from mbabench.tasks import get_task

    spec = get_task(task)
    if frames is not None and timesteps is not None:
        raise MbabenchError("give --frames (VRL3) or --timesteps (PPO), not both")
    ckpt = train_expert(spec, out=out, profile=profile, budget=frames if frames is not None else timesteps,
                        device=device, resume=resume, encoder_weights=encoder, demos=demos)
    console.print(f"expert checkpoint: {ckpt}")


# ---------------------------------------------------------------- policies (train, eval)


# ---------------------------------------------------------------- sweep and report


# ---------------------------------------------------------------- entry point
def main() -> None:
    try:
        app(standalone_mode=False)
    except MbabenchError as e:
        err_console.print(f"[bold red]error:[/] {e}", highlight=False, soft_wrap=True)
        sys.exit(2)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort:
        err_console.print("aborted")
        sys.exit(130)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)
    except Exception as e:
        # Usage errors (bad option, missing argument) from the click that typer vendors.
        if hasattr(e, "show") and hasattr(e, "exit_code"):
            e.show()
            sys.exit(e.exit_code)
        raise


if __name__ == "__main__":
    main()
