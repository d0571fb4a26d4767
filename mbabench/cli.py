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


# ---------------------------------------------------------------- experts (train-expert)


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
