"""The suite adapter contract: what every simulator adapter returns, and a checker for it.

Every suite exposes `make_env(spec: TaskSpec, seed: int | None = None, *, num_points=None,
image_size=None, render=True, protocol="mbabench") -> gymnasium.Env` whose

* `reset(seed=...)` -> (obs, info) and `step(action)` -> (obs, reward, terminated, truncated, info);
* `obs` is a dict with at least `point_cloud` (N, 6) float32 xyz+rgb in the suite's point-cloud
  frame, `image` (H, W, 3) uint8, `agent_pos` (S,) float32, `object_pose` (7,) float32 = xyz +
  wxyz quaternion of `spec.object` read from the simulator in the point-cloud frame; optional
  `depth` (H, W) float32 and `full_state` (D,) float32 (the raw state an expert acts on);
* `info["success"]` is the per-step success flag (bool); the episode-level rule (any step vs end of
  episode) is `spec.success` and is applied by the evaluator (`mbabench.evaluate.SCORING`), not the env;
* the episode truncates after `spec.episode_length` policy steps;
* with `render=False` the env skips cameras (`point_cloud`/`image`/`depth` are absent), for fast
  expert training;
* the env keeps its `TaskSpec` as `env.task_spec` (gymnasium's `Env.spec` is its own `EnvSpec`);
* optionally `video_frame(size) -> VideoFrame`: the suite's camera rendered at `size` x `size` for
  rollout videos, with the matrices that project point-cloud-frame points (object poses) into it.
  It must not change the simulation or the observations (a separate render of the same camera).
* optionally `observe_keys(keys)`: which camera-derived keys (`point_cloud`, `image`, `depth`) the
  following `step()` calls compute; `None` (the default) = all of them. A key left out repeats its
  last computed value, and with none wanted the camera is not rendered at all. `reset()` always
  computes every key. The evaluator uses it to skip the frames the policy never reads (between two
  chunks it reads only the last `n_obs_steps`); it must change neither the simulation nor any value
  a computed key takes, so a suite whose observations draw from a random stream (DexArt's cloud
  sampling) does not offer it.

Policies never import a suite and suites never import a policy: this dict is the whole interface.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec

CAMERA_KEYS = (C.POINT_CLOUD, C.IMAGE, C.DEPTH)
"""the observation keys computed from the observation camera (what `observe_keys` can skip)"""


class ObservedKeys:
    """A suite env's `observe_keys` state: which camera keys its next step computes, and the last
    value of each (what a skipped key repeats, so the vector env's observation keeps every key)."""

    def __init__(self):
        self.wanted: frozenset[str] | None = None  # None = every key
        self._last: dict[str, np.ndarray] = {}

    def set(self, keys) -> None:
        """`keys`: the keys to compute (others, such as agent_pos, are always computed), or None for all."""
        self.wanted = None if keys is None else frozenset(keys) & frozenset(CAMERA_KEYS)

    def wants(self, key: str, every_key: bool = False) -> bool:
        return every_key or self.wanted is None or key in self.wanted

    def any_wanted(self, every_key: bool = False) -> bool:
        return every_key or self.wanted is None or bool(self.wanted)

    def complete(self, obs: dict) -> dict:
        """Remember the camera keys `obs` has; give the ones it lacks their last value."""
        for key in CAMERA_KEYS:
            if key in obs:
                self._last[key] = obs[key]
            elif key in self._last:
                obs[key] = self._last[key]
        return obs


@dataclasses.dataclass
class VideoFrame:
    """One rollout-video frame and its camera, OpenCV conventions (x right, y down, z forward).

    A point p of the point-cloud frame lands at pixel (u, v) = (x / z, y / z) of K @ (R p + t), with
    [R | t] = `extrinsics[:3]`; u, v in continuous pixel coordinates of `rgb` (pixel centres at +0.5).
    """

    rgb: np.ndarray  # (S, S, 3) uint8, upright, as a person would look at it
    intrinsics: np.ndarray  # (3, 3) K
    extrinsics: np.ndarray  # (4, 4) point-cloud frame -> camera frame


def check_obs(obs: dict, spec: TaskSpec, num_points: int | None = None, image_size: int | None = None, render: bool = True) -> None:
    """Assert the observation contract; raises MbabenchError naming the first violated key."""
    n = num_points or spec.num_points
    s = image_size or spec.image_size
    expect: dict[str, tuple[tuple[int, ...], type]] = {
        C.AGENT_POS: ((spec.agent_pos_dim,), np.float32),
        C.OBJECT_POSE: ((7,), np.float32),
    }
    if render:
        expect[C.POINT_CLOUD] = ((n, 6), np.float32)
        expect[C.IMAGE] = ((s, s, 3), np.uint8)
    for key, (shape, dtype) in expect.items():
        if key not in obs:
            raise MbabenchError(f"{spec.id}: observation lacks {key!r} (has {', '.join(obs)})")
        v = obs[key]
        if not isinstance(v, np.ndarray) or v.shape != shape or v.dtype != dtype:
            got = (getattr(v, "shape", None), getattr(v, "dtype", type(v)))
            raise MbabenchError(f"{spec.id}: {key} should be {shape} {np.dtype(dtype)}, got {got}")
        if key != C.IMAGE and not np.all(np.isfinite(v)):
            raise MbabenchError(f"{spec.id}: {key} has non-finite values")
    q = obs[C.OBJECT_POSE][3:]
    if abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
        raise MbabenchError(f"{spec.id}: object_pose quaternion is not unit (norm {np.linalg.norm(q):.4f})")


def check_env(env, spec: TaskSpec, seed: int = 0, steps: int = 3, **kwargs) -> None:
    """Contract check for CI: keys, shapes, dtypes, and seeded determinism of reset + random steps."""

    def rollout():
        obs, _ = env.reset(seed=seed)
        check_obs(obs, spec, **kwargs)
        trace = [obs]
        rng = np.random.default_rng(seed)
        for _ in range(steps):
            action = rng.uniform(-1, 1, size=env.action_space.shape).astype(np.float32)
            obs, _, _, _, info = env.step(action)
            check_obs(obs, spec, **kwargs)
            if "success" not in info:
                raise MbabenchError(f"{spec.id}: step info lacks 'success'")
            trace.append(obs)
        return trace

    if env.action_space.shape != (spec.action_dim,):
        raise MbabenchError(f"{spec.id}: action space {env.action_space.shape}, registry says ({spec.action_dim},)")
    a, b = rollout(), rollout()
    for t, (oa, ob) in enumerate(zip(a, b)):
        for k in oa:
            if not np.array_equal(oa[k], ob[k]):
                raise MbabenchError(f"{spec.id}: {k} differs between two rollouts with seed {seed} at step {t}")


def load_torch_compiler_first() -> None:
    """Import torch's compiler stack (triton, which links its own LLVM) before a renderer loads Mesa's LLVM.

    On CPU, MuJoCo (EGL llvmpipe) and SAPIEN (lavapipe) render through Mesa's LLVM; if triton is
    loaded afterwards, its static initialisers segfault. Building any torch optimizer imports it, so
    a process that renders first and trains or loads an expert later (generate-demos over several
    suites, the test session) crashed. Call before creating a GL/Vulkan context; cheap after the first call.
    """
    try:
        import torch._dynamo  # noqa: F401
    except ImportError:  # torch without its compiler stack: nothing to order
        pass

