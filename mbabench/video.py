"""Rollout videos: frames of the suite's camera with the step count, the success flag and, for MBA
policies, the object motion the object head predicted drawn next to the path the object took.

The evaluator feeds an `EpisodeRecorder` per recorded episode: a `VideoFrame` (suite contract,
`mbabench.suites.base`) after reset and after every env step, the object pose of that step, and
each chunk's predicted motion. Drawing waits for the episode's end, so each frame can show the
current chunk's prediction beside what the object actually did over the same window:

* green: the object's actual path over the chunk's window (thick up to the current step, then thin),
  and a ring at the object's current position;
* magenta: the path the object head predicted for that window, a dot per predicted frame;
* top bar: step count and the success flag (green once the episode has succeeded).

Encoding is H.264 (yuv420p, so browsers play it) through imageio's ffmpeg plugin (the ffmpeg
binary ships in the imageio-ffmpeg wheel).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbabench.errors import MbabenchError
from mbabench.io import refused_writes
from mbabench.motion import window_times

FPS = 20
ACTUAL_BGR = (60, 200, 60)
PREDICTED_BGR = (230, 60, 230)
LINE_SCALE_AT = 256  # the frame size (pixels per side) at which the drawn lines have their base widths


def project(points: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points -> (N, 2) pixel coordinates (u right, v down) and (N,) in-front-of-camera mask."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cam = p @ extrinsics[:3, :3].T + extrinsics[:3, 3]
    front = cam[:, 2] > 1e-6
    z = np.where(front, cam[:, 2], 1.0)
    uv = (cam @ intrinsics.T)[:, :2] / z[:, None]
    return uv, front


def _polyline(img, uv: np.ndarray, ok: np.ndarray, color, thickness: int) -> None:
    import cv2

    pts = [np.round(p * 16).astype(np.int32) for p, k in zip(uv, ok) if k]  # 4 fractional bits
    if len(pts) >= 2:
        cv2.polylines(img, [np.stack(pts)], False, color, thickness, cv2.LINE_AA, shift=4)


def draw_frame(rgb: np.ndarray, step: int, success: bool, actual_uv=None, actual_ok=None, now: int = 0,
               pred_uv=None, pred_ok=None) -> np.ndarray:
    """One annotated frame (H, W, 3) uint8; `now` = how many of the actual points lie in the past."""
    import cv2

    img = np.ascontiguousarray(rgb[..., ::-1])  # cv2 draws in BGR
    scale = img.shape[0] / LINE_SCALE_AT
    if actual_uv is not None:
        _polyline(img, actual_uv[: now + 1], actual_ok[: now + 1], ACTUAL_BGR, max(1, round(2 * scale)))
        _polyline(img, actual_uv[now:], actual_ok[now:], ACTUAL_BGR, 1)
        if actual_ok[now]:  # the object now: visible even while it has not moved
            cv2.circle(img, tuple(np.round(actual_uv[now] * 16).astype(int)), max(2, round(3 * scale)) * 16, ACTUAL_BGR, 1,
                       cv2.LINE_AA, shift=4)
    if pred_uv is not None:
        _polyline(img, pred_uv, pred_ok, PREDICTED_BGR, max(1, round(scale)))
        for p, k in zip(pred_uv, pred_ok):
            if k:
                cv2.circle(img, tuple(np.round(p * 16).astype(int)), max(1, round(2 * scale)) * 16, PREDICTED_BGR, -1,
                           cv2.LINE_AA, shift=4)
    bar = max(14, round(18 * scale))
    img[:bar] = (img[:bar] * 0.35).astype(np.uint8)
    font, fs = cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale
    y = bar - max(3, round(5 * scale))
    cv2.putText(img, f"step {step}", (4, y), font, fs, (255, 255, 255), 1, cv2.LINE_AA)
    label, color = ("success", (80, 220, 80)) if success else ("no success yet", (200, 200, 200))
    (w, _), _ = cv2.getTextSize(label, font, fs, 1)
    cv2.putText(img, label, (img.shape[1] - w - 4, y), font, fs, color, 1, cv2.LINE_AA)
    return img[..., ::-1]


def write_mp4(frames: list[np.ndarray], path: Path | str, fps: int = FPS) -> Path:
    """Encode (H, W, 3) uint8 frames as an H.264 MP4, atomically."""
    import os

    import imageio.v2 as imageio

    if not frames:
        raise MbabenchError(f"{path}: no frames to write")
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.mp4")  # ffmpeg picks the container from the suffix
    with refused_writes(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            # macro_block_size=1 keeps the size as given (frames are square, even-sized by construction)
            with imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                                    macro_block_size=1, ffmpeg_log_level="error", output_params=["-movflags", "+faststart"]) as w:
                for f in frames:
                    w.append_data(np.asarray(f, dtype=np.uint8))
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return path


class EpisodeRecorder:
    """Collects one episode's frames, object poses and predicted chunks; `finish` draws and encodes."""

    def __init__(self, n_obs_steps: int, lead: int = 0):
        self.n_obs_steps, self.lead = n_obs_steps, lead  # lead: mbabench.motion.motion_lead
        self.frames: list = []  # VideoFrame per env time 0 ... L-1
        self.poses: list[np.ndarray] = []  # (7,) object pose per env time
        self.flags: list[bool] = []  # success flag per env time (False at reset)
        self.chunks: list[tuple[int, np.ndarray]] = []  # (step, predicted (horizon, 9)) per chunk

    def add_frame(self, frame, object_pose: np.ndarray, success: bool) -> None:
        self.frames.append(frame)
        self.poses.append(np.asarray(object_pose, dtype=np.float64))
        self.flags.append(bool(success))

    def add_chunk(self, step: int, predicted: np.ndarray | None) -> None:
        if predicted is not None:
            self.chunks.append((int(step), np.asarray(predicted, dtype=np.float64)))

    def render(self, success_any: bool = True) -> list[np.ndarray]:
        """The annotated frames. The success flag shown is `any step so far` (MetaWorld's rule) with
        `success_any`, else the current step's (the end-of-episode rule of Adroit and DexArt)."""
        track = np.stack(self.poses)
        out, ok_so_far, c = [], False, -1
        for t, frame in enumerate(self.frames):
            ok_so_far = (ok_so_far or self.flags[t]) if success_any else self.flags[t]
            while c + 1 < len(self.chunks) and self.chunks[c + 1][0] <= t:
                c += 1
            kw = {}
            if c >= 0:
                step, pred = self.chunks[c]
                times = window_times(step, self.n_obs_steps, len(pred), self.lead)
                known = times < len(track)
                actual = track[np.clip(times, 0, len(track) - 1), :3]
                a_uv, a_front = project(actual, frame.intrinsics, frame.extrinsics)
                p_uv, p_front = project(pred[:, :3], frame.intrinsics, frame.extrinsics)
                kw = {"actual_uv": a_uv, "actual_ok": a_front & known, "now": int(np.searchsorted(times, t, side="right") - 1),
                      "pred_uv": p_uv, "pred_ok": p_front}
            out.append(draw_frame(frame.rgb, t, ok_so_far, **kw))
        return out

    def finish(self, path: Path | str, success_any: bool = True) -> Path:
        return write_mp4(self.render(success_any), path)
