"""The options several verbs share, declared once (`typing.Annotated` aliases), so that they are spelt, typed and
explained alike wherever they appear; a verb gives the default (`device: DeviceOption = "auto"`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

DeviceOption = Annotated[str, typer.Option(help="auto, cpu or cuda[:k]")]
SetOption = Annotated[Optional[list[str]], typer.Option(
    "--set", help="override a profile field, e.g. --set training.num_epochs=3 (repeatable)")]
EvalSetOption = Annotated[Optional[list[str]], typer.Option(
    "--set", help="override an evaluation field, e.g. --set eval.protocol=dp3 (repeatable)")]
ProfileOption = Annotated[str, typer.Option(help="paper (the full protocol), cpu or smoke")]
LoggerOption = Annotated[str, typer.Option(help="also log to an experiment tracker: none, tensorboard or wandb (offline "
                                                "without an account); the Parquet logs stay the source of truth")]

SuiteOption = Annotated[Optional[str], typer.Option(help="metaworld, adroit, dexart or all (comma-separated)")]
TasksOption = Annotated[Optional[str], typer.Option(help="comma-separated task ids (e.g. metaworld/hammer,adroit/door)")]
GroupOption = Annotated[Optional[str], typer.Option(
    help="easy, medium, hard, very_hard, adroit, dexart (comma-separated)")]
DemosOption = Annotated[Path, typer.Option(help="the demo stores' folder, holding <suite>/<task>.zarr")]
StoresOutOption = Annotated[Path, typer.Option(help="folder for <suite>/<task>.zarr")]
LeRobotFormatOption = Annotated[str, typer.Option("--format", help="lerobot (LeRobotDataset v3: export writes v3.0, "
                                                                   "import reads v3.x)")]

RunOption = Annotated[Path, typer.Option(help="a run folder (holding config.json and checkpoint.pt)")]
BenchOutOption = Annotated[Optional[Path], typer.Option(help="the JSON file written (default under runs/bench/)")]
