"""LeRobot's own reader (the `lerobot-dataset` package) opening a dataset folder, for the round-trip test.

Its video decoding goes through `torchvision.io.VideoReader` (backend "pyav"), which recent
torchvision releases removed, or torchcodec, which needs system FFmpeg libraries; `VideoReader` is
given back here as a few lines over PyAV, the library it wrapped, so the package's own decoding
code (seek, timestamp tolerance, frame choice) runs unchanged.
"""

from __future__ import annotations

from pathlib import Path


class _PyAVVideoReader:
    """The part of torchvision's VideoReader LeRobot uses: seek, iterate {"pts", "data"}, `.container`."""

    def __init__(self, path: str, stream: str = "video"):
        import av

        self.container = av.open(path)
        self._stream = self.container.streams.video[0]
        self._start = 0.0

    def seek(self, ts: float, keyframes_only: bool = False) -> None:  # noqa: ARG002 - decoded from the start
        self._start = ts

    def __iter__(self):
        import torch

        for frame in self.container.decode(self._stream):
            yield {"pts": float(frame.pts * self._stream.time_base),
                   "data": torch.from_numpy(frame.to_ndarray(format="rgb24")).permute(2, 0, 1)}


def lerobot_dataset(root: Path | str):
    """`ledataset.LeRobotDataset` over the local folder `root` (no hub access), PyAV decoding its videos."""
    import torchvision
    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    if not hasattr(torchvision.io, "VideoReader"):
        torchvision.io.VideoReader = _PyAVVideoReader
        torchvision.set_video_backend = lambda backend: None
    return LeRobotDataset("local/" + Path(root).name, root=root, video_backend="pyav")
