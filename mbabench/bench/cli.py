"""`mbabench bench ...`: the speed and memory benchmarks' verbs, one short function each, as `mbabench.cli`'s.

The group is added to the `mbabench` app by `mbabench.cli`; each verb calls its benchmark (`demos`, `policy`, `train`,
`eval`), prints the tables the benchmark's module draws and writes the result as JSON.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from mbabench.bench.demos import DEFAULT_TASKS
from mbabench.cli_options import BenchOutOption, DemosOption, DeviceOption, ProfileOption, RunOption, SetOption
from mbabench.errors import MbabenchError
from mbabench.io import check_writable_dir, check_writable_file

bench_app = typer.Typer(no_args_is_help=True, help="Speed and memory benchmarks (ratios against a baseline in the same process).")
console = Console()


@bench_app.command("demos")
def bench_demos_cmd(
    tasks: str = typer.Option(",".join(DEFAULT_TASKS), help="comma-separated MetaWorld task ids"),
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


def _bench_done(lines: list, path: Path, res: dict) -> None:
    """A bench's tables and lines, then its result as JSON."""
    from mbabench.io import write_json

    for line in lines:
        console.print(line, highlight=False)
    write_json(path, res)
    console.print(f"written: {path}")


@bench_app.command("policy")
def bench_policy_cmd(
    device: DeviceOption = "auto",
    config: str = typer.Option("cpu", help="architecture sizes of this profile: paper or cpu (or smoke)"),
    task: str = typer.Option("metaworld/hammer", help="task whose observation/action shapes are used"),
    batch: Optional[int] = typer.Option(None, help="training batch size (default: the profile's)"),
    repeats: int = typer.Option(5, help="timed repetitions (median reported)"),
    out: BenchOutOption = None, set_: SetOption = None,
) -> None:
    """Per-chunk inference latency, training step time and peak memory of dp, dp_mba, dp3, dp3_mba:
    the plain fp32 eager path and the fast path side by side."""
    from mbabench.bench.policy import bench_policy, policy_lines
    from mbabench.profiles import parse_overrides

    check_writable_file(out) if out is not None else check_writable_dir(Path("runs/bench"))
    res = bench_policy(device=device, config=config, task=task, batch_size=batch, repeats=repeats,
                       overrides=parse_overrides(set_))
    _bench_done(policy_lines(res), out or Path("runs/bench") / f"policy_{config}_{res['device'].replace(':', '')}.json", res)


@bench_app.command("train")
def bench_train_cmd(
    task: str = typer.Option("metaworld/drawer-open", help="task of the short runs (its demos must exist)"),
    policies: str = typer.Option("dp3,dp3_mba,dp,dp_mba", help="comma-separated policy ids"),
    profile: ProfileOption = "cpu",
    steps: int = typer.Option(10, help="training steps per run"),
    episodes: int = typer.Option(2, help="episodes of the one evaluation"),
    demos: DemosOption = Path("data"), device: DeviceOption = "auto", set_: SetOption = None, out: BenchOutOption = None,
) -> None:
    """Whole short runs (N steps + one evaluation), plain fp32 eager path vs the fast path, timed end to end."""
    from mbabench.bench.train import bench_train, train_table
    from mbabench.profiles import parse_overrides
    from mbabench.sweep.plan import parse_policies

    path = check_writable_file(out or Path("runs/bench") / f"train_{profile}.json")
    res = bench_train(task, tuple(parse_policies(policies)), profile, steps, episodes, demos, device, parse_overrides(set_))
    _bench_done([train_table(res, steps, episodes)], path, res)


@bench_app.command("eval")
def bench_eval_cmd(
    run: RunOption,
    episodes: int = typer.Option(20, help="episodes (seeds seed_base + k)"),
    modes: str = typer.Option("batched,sequential,async", help="comma-separated: batched, every_frame, sequential, async"),
    device: DeviceOption = "auto", out: BenchOutOption = None,
) -> None:
    """One checkpoint, the same episodes: batched vs one after another (DP3) vs async envs; wall times and scores."""
    from mbabench.bench.eval import bench_eval, eval_table
    from mbabench.tasks import split_commas

    path = check_writable_file(out or Path("runs/bench") / "eval.json")
    res = bench_eval(run, episodes, tuple(split_commas(modes)), device)
    _bench_done([eval_table(res, episodes)], path, res)
