"""Experiment-tracker logging (`--logger none|tensorboard|wandb`): a mirror of the run's Parquet logs.

The Parquet files stay the source of truth (the report reads only them); a tracker gets the same
scalars as they are written (`train/<column>` per epoch from train_log.parquet, `eval/<column>`
per evaluation from evals.parquet, x axis = the optimizer step) and the rollout videos.

* `tensorboard`: event files under `<run>/tensorboard/` (torch's SummaryWriter); videos as
  animated GIFs in TensorBoard's image plugin (`eval/video_<k>`), encoded by imageio.
* `wandb`: a run under `<run>/wandb/`, **offline** unless an account is configured (WANDB_API_KEY,
  or a `wandb login` entry in ~/.netrc) or WANDB_MODE says otherwise, so nothing needs the network;
  `wandb sync <run>/wandb/offline-run-*` uploads it later. Videos go up as the MP4 files.
* `none`: nothing.

A resumed run appends to the same tensorboard folder / wandb run id, so the curves continue.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from mbabench.errors import MbabenchError

LOGGERS = ("none", "tensorboard", "wandb")
TENSORBOARD_DIR = "tensorboard"
WANDB_DIR = "wandb"


def check_logger(kind: str) -> str:
    if kind not in LOGGERS:
        raise MbabenchError(f"unknown logger {kind!r}; valid: {', '.join(LOGGERS)}")
    return kind


class Tracker:
    """No-op base: the `none` logger."""

    def log_scalars(self, prefix: str, row: dict, step: int) -> None:
        pass

    def log_video(self, tag: str, path: Path, step: int) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _numbers(row: dict) -> dict[str, float]:
    """The numeric, finite entries of a log row (strings such as `protocol` and NaNs are skipped)."""
    out = {}
    for k, v in row.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            try:
                v = float(v)  # numpy scalars
            except (TypeError, ValueError):
                continue
        if math.isfinite(float(v)):
            out[k] = float(v)
    return out


class TensorBoardTracker(Tracker):
    def __init__(self, folder: Path):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise MbabenchError("--logger tensorboard needs the tensorboard package: pip install tensorboard") from None
        self.writer = SummaryWriter(log_dir=str(Path(folder) / TENSORBOARD_DIR))

    def log_scalars(self, prefix: str, row: dict, step: int) -> None:
        for k, v in _numbers(row).items():
            self.writer.add_scalar(f"{prefix}/{k}", v, global_step=step)
        self.writer.flush()

    def log_video(self, tag: str, path: Path, step: int) -> None:
        # SummaryWriter.add_video needs moviepy; TensorBoard shows an animated GIF in an image
        # summary, which is what add_video writes too, so we build that summary ourselves.
        import imageio.v3 as iio
        from tensorboard.compat.proto.summary_pb2 import Summary

        frames = iio.imread(path, plugin="FFMPEG")[::2, ::2, ::2]  # every 2nd frame at half size
        gif = iio.imwrite("<bytes>", frames, extension=".gif", duration=100, loop=0)
        image = Summary.Image(height=int(frames.shape[1]), width=int(frames.shape[2]), colorspace=3,
                              encoded_image_string=bytes(gif))
        self.writer._get_file_writer().add_summary(Summary(value=[Summary.Value(tag=tag, image=image)]), step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


def _wandb_mode() -> str:
    """`online` only when an account is configured and WANDB_MODE does not say otherwise."""
    if os.environ.get("WANDB_MODE"):
        return os.environ["WANDB_MODE"]
    if os.environ.get("WANDB_API_KEY"):
        return "online"
    netrc = Path(os.environ.get("NETRC", Path.home() / ".netrc"))
    try:
        if "api.wandb.ai" in netrc.read_text():
            return "online"
    except OSError:
        pass
    return "offline"


class WandbTracker(Tracker):
    def __init__(self, folder: Path, name: str, config: dict):
        try:
            import wandb
        except ImportError:
            raise MbabenchError("--logger wandb needs the wandb package: pip install wandb") from None
        folder = Path(folder)
        (folder / WANDB_DIR).mkdir(parents=True, exist_ok=True)
        # One wandb run id per run folder, so a resumed run continues the same curves.
        run_id = "mbabench-" + "".join(c if c.isalnum() else "-" for c in name).strip("-")[:100]
        self.wandb = wandb
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "mbabench"), name=name, id=run_id, resume="allow",
                              dir=str(folder), mode=_wandb_mode(), config=config,
                              settings=wandb.Settings(silent=True, console="off", x_disable_stats=True))
        self.run.define_metric("trainer/step")
        self.run.define_metric("*", step_metric="trainer/step")

    def log_scalars(self, prefix: str, row: dict, step: int) -> None:
        self.run.log({f"{prefix}/{k}": v for k, v in _numbers(row).items()} | {"trainer/step": step})

    def log_video(self, tag: str, path: Path, step: int) -> None:
        self.run.log({tag: self.wandb.Video(str(path), format="mp4"), "trainer/step": step})

    def close(self) -> None:
        self.run.finish()


def make_tracker(kind: str, folder: Path, name: str = "", config: dict | None = None) -> Tracker:
    """The tracker for one run folder (`name` = the run key, `config` = the resolved profile)."""
    kind = check_logger(kind)
    if kind == "tensorboard":
        return TensorBoardTracker(folder)
    if kind == "wandb":
        return WandbTracker(folder, name or Path(folder).name, config or {})
    return Tracker()
