"""`mbabench bench demos`: MetaWorld env steps/s on one core, without cameras, with our tuned
rendering, and with MuJoCo's default rendering (the baseline), all measured in the same process.

The default baseline is what a straightforward port of DP3's observation code costs: a
`mujoco.Renderer` per image (84x84 RGB, 128x128 depth) at MuJoCo's default quality (4x
multisampling, shadows and reflections on), plus the same back-projection, crop and FPS.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from mbabench import constants as C
from mbabench.tasks import TaskSpec

DEFAULT_TASKS = ("metaworld/drawer-open", "metaworld/pick-place", "metaworld/assembly")


@dataclass
class BenchRow:
    task: str
    mode: str  # no render | tuned render | default render (the last two: point cloud + image)
    steps_per_s: float

    @property
    def ms_per_step(self) -> float:
        return 1000.0 / self.steps_per_s


def pin_one_core() -> int | None:
    """Run this process (and llvmpipe's render threads, which it spawns later) on one CPU core."""
    # llvmpipe rasterises with one thread per core by default; on one core extra threads only cost.
    os.environ.setdefault("LP_NUM_THREADS", "1")
    if not hasattr(os, "sched_setaffinity"):
        return None
    core = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    return core


def _time_steps(env, steps: int, seed: int, observe=None) -> float:
    """Steps/s of `steps` random-action env steps (reset excluded); `observe()` runs after each step."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(steps, env.action_space.shape[0])).astype(np.float32)
    env.reset(seed=seed)
    start = time.perf_counter()
    for t in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[t])
        if observe is not None:
            observe()
        if terminated or truncated:
            env.reset(seed=seed + t)
    return steps / (time.perf_counter() - start)


def _default_render_observer(env, spec: TaskSpec):
    """Renders each step the default way: two mujoco.Renderer passes at default quality."""
    import mujoco

    from mbabench.suites import metaworld as mw
    from mbabench.suites.mujoco_camera import crop_and_sample

    raw = env.unwrapped_metaworld
    model, data = raw.model, raw.data
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, spec.camera)
    model.cam_pos[cam] = mw.CAMERA_POS
    model.vis.map.znear, model.vis.map.zfar = mw.ZNEAR, mw.ZFAR
    rgb = mujoco.Renderer(model, spec.image_size, spec.image_size)
    depth = mujoco.Renderer(model, spec.depth_size, spec.depth_size)
    depth.enable_depth_rendering()
    size = spec.depth_size
    f = 0.5 * size / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
    uv = (np.arange(size) + 0.5 - size / 2) / f
    u, v = np.meshgrid(uv, -uv)  # mujoco.Renderer returns rows top-down
    rays = np.stack([u, v, -np.ones_like(u)], axis=-1).reshape(-1, 3)
    lo, hi = np.asarray(spec.crop_min), np.asarray(spec.crop_max)

    def observe():
        rgb.update_scene(data, camera=cam)
        image = rgb.render()
        depth.update_scene(data, camera=cam)
        d = depth.render()
        points = (rays * d.reshape(-1, 1)) @ data.cam_xmat[cam].reshape(3, 3).T + data.cam_xpos[cam]
        colors = np.zeros_like(points)  # a default pipeline needs a third (RGB 128) pass for colours; not counted
        crop_and_sample(points, colors, lo, hi, spec.num_points)
        return image

    def close():
        rgb.close()
        depth.close()

    return observe, close


def bench_demos(tasks: list[TaskSpec], steps: int = 200, seed: int = 0, baseline_steps: int = 50) -> list[BenchRow]:
    """Steps/s per task and mode. The default-render baseline is slow, so it runs `baseline_steps`."""
    from mbabench.suites import make_env

    rows = []
    for spec in tasks:
        env = make_env(spec, render=False)
        rows.append(BenchRow(spec.id, "no render", _time_steps(env, steps, seed)))
        env.close()
        env = make_env(spec, render=True)
        obs, _ = env.reset(seed=seed)
        assert C.POINT_CLOUD in obs and C.IMAGE in obs
        rows.append(BenchRow(spec.id, "tuned render", _time_steps(env, steps, seed)))
        env.close()
        env = make_env(spec, render=False)
        observe, close = _default_render_observer(env, spec)
        rows.append(BenchRow(spec.id, "default render", _time_steps(env, baseline_steps, seed, observe)))
        close()
        env.close()
    return rows


def bench_table(rows: list[BenchRow], core: int | None):
    from rich.table import Table

    table = Table(title=f"MetaWorld env steps/s on one core (core {core}), random actions; render = point cloud + image")
    for col in ("task", "mode", "steps/s", "ms/step", "vs default"):
        table.add_column(col, justify="left" if col in ("task", "mode") else "right")
    default = {r.task: r.steps_per_s for r in rows if r.mode.startswith("default")}
    for r in rows:
        ratio = f"{r.steps_per_s / default[r.task]:.1f}x" if r.mode.startswith("tuned") else ""
        table.add_row(r.task, r.mode, f"{r.steps_per_s:.0f}", f"{r.ms_per_step:.1f}", ratio)
    return table
