"""MetaWorld (metaworld 3.1.1, v3 tasks, MuJoCo 3.3) as a gymnasium env with DP3's observations.

Everything MetaWorld-specific lives here: how the raw env is built and seeded, the camera, the
point cloud, the crop bounds, which state is `agent_pos`, and how object poses are read.

Observation (see `mbabench.suites.base` for the contract):
  point_cloud (N, 6) float32  xyz (metres, WORLD frame) + rgb (0-255) of camera `corner2`
  image       (S, S, 3) uint8 RGB of the same camera, upright
  depth       (D, D) float32  linear metric depth of the same camera (D = spec.depth_size, 128)
  agent_pos   (9,) float32    DP3's robot state: hand pos, rightEndEffector, leftEndEffector sites
  full_state  (39,) float32   MetaWorld's raw goal-observable observation (what the scripted expert reads)
  object_pose (7,) float32    world xyz + wxyz quaternion of body `spec.object`, read from MuJoCo

Deviations from DP3 (docs/protocol.md §1.1), each explained where it happens:
  * the point cloud is back-projected with corner2's real pose into the world frame, and cropped by
    world-frame bounds (tasks.yaml: everything 2 mm above the table top), instead of DP3's
    camera-frame cloud with a hand-tuned rotation whose crop removes the table only roughly;
  * reset(seed=s) places objects from `s` only (DP3 draws placements from the global np.random);
  * the first observation after reset is recomputed after mj_forward (MetaWorld's is stale for
    tasks that move fixtures in reset_model);
  * one N for demos and evaluation (DP3 saved 1024 points, evaluated with 512);
  * the RGB image is upright and 84x84, area-downsampled from the 128x128 render (DP3's `img` is
    corner2's raw, 180°-rotated 128x128 frame);
  * fewer than N cropped points are padded by repetition (DP3 pads zeros); it does not happen here.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: offscreen rendering without X

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402

# DP3 moves corner2 closer to the table and sets the clip planes (docs/protocol.md §1.1).
CAMERA_POS = (0.6, 0.295, 0.8)
ZNEAR, ZFAR = 0.1, 1.5  # fractions of model.stat.extent, as MuJoCo defines them
FPS_TREE_HEIGHT = 3  # fpsample's KD-tree height; 3 is fastest for the ~3-5k points left after cropping
PROTOCOLS = ("mbabench",)


def keep_demo(step_infos: list[dict]) -> bool:
    """DP3's MetaWorld demo filter: the expert succeeded on at least 5 steps (gen_demonstration_expert.py)."""
    return sum(bool(info.get("success", False)) for info in step_infos) >= 5


def store_attrs(spec: TaskSpec) -> dict:
    """Camera and frame settings recorded in every demo store (mbabench.demos.generate)."""
    return {"camera_pos": list(CAMERA_POS), "camera_znear": ZNEAR, "camera_zfar": ZFAR, "point_cloud_frame": "world",
            "image_orientation": "upright", "object_pose_frame": "world", "quaternion": "wxyz"}


def _raw_env(env_id: str):
    """The bare SawyerXYZEnv, goal observable, with placements drawn from the env's own seeded RNG.

    We skip `gym.make('Meta-World/MT1')`: its wrappers add a 500-step TimeLimit, success
    auto-termination and a fixed list of 50 pre-drawn placements; DP3 also uses the bare
    goal-observable class with `_freeze_rand_vec=False`.
    """
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    if env_id not in ALL_V3_ENVIRONMENTS:
        raise MbabenchError(f"unknown MetaWorld env id {env_id!r} (metaworld 3.1.1 has {len(ALL_V3_ENVIRONMENTS)} v3 tasks)")
    env = ALL_V3_ENVIRONMENTS[env_id]()
    env._partially_observable = False  # the goal is part of the 39-d obs, as the scripted policies expect
    del env.sawyer_observation_space  # a cached property that depends on _partially_observable
    env._set_task_called = True  # we set placements ourselves instead of MetaWorld's Task objects
    env._freeze_rand_vec = False  # re-sample object/goal placement at every reset...
    env.seeded_rand_vec = True  # ...from env.np_random (seeded in reset) rather than the global np.random
    return env


def object_body_id(model, spec: TaskSpec) -> int:
    """The MuJoCo body id of `spec.object`: a body name, or `geom:<name>` / `joint:<name>` for the
    body owning that geom or joint.

    The prefixed forms exist for moving parts whose body has no name: the plate of the
    plate-slide tasks (geom `puck`) and the dial-turn knob (hinge `knob_Joint_1`).
    """
    kind, _, name = spec.object.rpartition(":")
    try:
        if kind == "geom":
            return int(model.geom_bodyid[model.geom(name).id])
        if kind == "joint":
            return int(model.jnt_bodyid[model.joint(name).id])
        if kind == "":
            return model.body(name).id
    except KeyError:
        raise MbabenchError(f"{spec.id}: MuJoCo {kind or 'body'} {name!r} (tasks.yaml `object`) does not exist") from None
    raise MbabenchError(f"{spec.id}: tasks.yaml `object` {spec.object!r}: use a body name, geom:<name> or joint:<name>")


class _OffscreenCamera:
    """One fixed camera rendered once per frame into RGB and linear depth (one GL pass for both).

    MuJoCo's `mujoco.Renderer` renders depth and RGB in two passes; reading both buffers of one
    pass halves the cost (depth is then read without MuJoCo's segmentation-mode trick, which only
    matters near the far plane, where every point is cropped anyway). Shadows, reflections and multisampling are off: on CPU (llvmpipe) they
    cost ~10x and add nothing the policies need (docs/probe.md §2).
    """

    def __init__(self, model, camera: str, size: int, image_size: int):
        self.model = model
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.cam_id < 0:
            raise MbabenchError(f"MetaWorld model has no camera {camera!r}")
        model.vis.quality.offsamples = 0
        model.vis.map.znear, model.vis.map.zfar = ZNEAR, ZFAR
        self.size, self.image_size = size, image_size
        if size > model.vis.global_.offwidth or size > model.vis.global_.offheight:
            raise MbabenchError(f"render size {size} exceeds MuJoCo's offscreen buffer")
        self.gl = mujoco.GLContext(size, size)
        self.gl.make_current()
        self.ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.ctx)
        self.ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # reversed Z: precise at range
        self.scene = mujoco.MjvScene(model, maxgeom=10_000)
        self.option = mujoco.MjvOption()
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = self.cam_id
        self.rgb = np.empty((size, size, 3), dtype=np.uint8)
        self.zbuf = np.empty((size, size), dtype=np.float32)
        self.rect = mujoco.MjrRect(0, 0, size, size)
        extent = model.stat.extent
        self.near, self.far = ZNEAR * extent, ZFAR * extent
        # Unit-depth ray of every pixel in the camera frame (x right, y up, looking along -z).
        # readPixels returns rows bottom-up (OpenGL), so row r sits at height (r + 0.5 - size/2).
        f = 0.5 * size / np.tan(np.deg2rad(model.cam_fovy[self.cam_id]) / 2)
        uv = (np.arange(size) + 0.5 - size / 2) / f
        u, v = np.meshgrid(uv, uv)  # u: column (x), v: row (y), both bottom-up
        self.rays = np.stack([u, v, -np.ones_like(u)], axis=-1).reshape(-1, 3)

    def render(self, data) -> None:
        """Render the current state into `self.rgb` and `self.zbuf` (rows bottom-up, as OpenGL reads them)."""
        self.gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self.option, None, self.cam, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        mujoco.mjr_render(self.rect, self.scene, self.ctx)
        mujoco.mjr_readPixels(self.rgb, self.zbuf, self.rect, self.ctx)

    def image(self) -> np.ndarray:
        """(image_size, image_size, 3) uint8 RGB, rows bottom-up.

        DP (image policy) sees 84x84 while the point cloud needs 128x128 depth. We area-downsample
        the one 128x128 render instead of rendering a second 84x84 pass: it costs 0.15 ms instead
        of ~7 ms and is anti-aliased (DP3 stored 128x128 `img`; its DP baseline resized to 84).
        """
        if self.image_size == self.size:
            return self.rgb
        import cv2

        return cv2.resize(self.rgb, (self.image_size, self.image_size), interpolation=cv2.INTER_AREA)

    def depth(self) -> np.ndarray:
        """(size, size) float32 metric depth along the optical axis, rows bottom-up."""
        z = self.zbuf.astype(np.float64)
        # Undo the reversed-Z perspective projection: z=1 at the near plane, z=0 at the far plane.
        return (self.near * self.far / (z * (self.far - self.near) + self.near)).astype(np.float32)

    def world_points(self, data, depth: np.ndarray) -> np.ndarray:
        """(size*size, 3) world-frame points of `depth` (bottom-up rows), using the camera's actual pose."""
        cam = self.rays * depth.reshape(-1, 1)
        return cam @ data.cam_xmat[self.cam_id].reshape(3, 3).T + data.cam_xpos[self.cam_id]

    def close(self) -> None:
        if self.gl is not None:
            self.gl.make_current()  # free the GL objects in this context, not in another env's current one
            self.ctx.free()
            self.gl.free()
            self.gl = None


def upright(img: np.ndarray) -> np.ndarray:
    """corner2 frames as read from OpenGL, bottom-up and with corner2's 180° roll, turned upright.

    OpenGL rows are bottom-up (a vertical flip), and corner2 is rolled by 180° in the MetaWorld
    scene (another flip of both axes, docs/probe.md §2), so upright = a horizontal flip.
    """
    return np.ascontiguousarray(img[:, ::-1])


def sample_points(points: np.ndarray, colors: np.ndarray, lo: np.ndarray, hi: np.ndarray, n: int) -> np.ndarray:
    """Crop to the box [lo, hi] and farthest-point-sample n points: (P,3),(P,3) -> (n, 6) float32.

    FPS runs on xyz only from index 0, deterministic as in DP3 (pytorch3d, random_start_point=False).
    DP3 zero-pads when fewer than n points survive the crop; we repeat sampled points instead, so no
    fake point appears at the origin (max-pooling encoders see the same set). It never happens with
    the default camera and crop.
    """
    import fpsample

    keep = np.all((points > lo) & (points < hi), axis=1)
    pts, rgb = points[keep], colors[keep]
    if len(pts) == 0:
        raise MbabenchError("point cloud is empty after cropping; check crop_min/crop_max in tasks.yaml")
    if len(pts) > n:
        idx = fpsample.bucket_fps_kdline_sampling(pts, n, h=FPS_TREE_HEIGHT, start_idx=0)
    else:
        idx = np.resize(np.arange(len(pts)), n)
    return np.concatenate([pts[idx], rgb[idx]], axis=1).astype(np.float32)


class MetaWorldEnv(gym.Env):
    """One MetaWorld v3 task with DP3's observations and a seeded, 200-step episode."""

    metadata = {"render_modes": []}

    def __init__(self, spec: TaskSpec, seed: int | None = None, *, num_points: int | None = None,
                 image_size: int | None = None, render: bool = True, protocol: str = "mbabench"):
        if protocol not in PROTOCOLS:
            raise MbabenchError(f"unknown protocol {protocol!r} for MetaWorld; valid: {', '.join(PROTOCOLS)}")
        self.task_spec = spec
        self.num_points = num_points or spec.num_points
        self.image_size = image_size or spec.image_size
        self.render_enabled = render
        self._env = _raw_env(spec.env_id)
        model, data = self._env.model, self._env.data
        self._object_id = object_body_id(model, spec)
        self._crop_lo = np.asarray(spec.crop_min, dtype=np.float64)
        self._crop_hi = np.asarray(spec.crop_max, dtype=np.float64)
        self._camera = None
        if render:
            self._camera = _OffscreenCamera(model, spec.camera, spec.depth_size, self.image_size)
            model.cam_pos[self._camera.cam_id] = CAMERA_POS
            mujoco.mj_forward(model, data)  # MuJoCo 3 keeps data.cam_xpos stale until the next forward
        self._seed = seed
        self._steps = 0
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(spec.action_dim,), dtype=np.float32)
        spaces = {
            C.AGENT_POS: gym.spaces.Box(-np.inf, np.inf, (spec.agent_pos_dim,), np.float32),
            C.FULL_STATE: gym.spaces.Box(-np.inf, np.inf, (39,), np.float32),
            C.OBJECT_POSE: gym.spaces.Box(-np.inf, np.inf, (7,), np.float32),
        }
        if render:
            s, d = self.image_size, spec.depth_size
            spaces[C.POINT_CLOUD] = gym.spaces.Box(-np.inf, np.inf, (self.num_points, 6), np.float32)
            spaces[C.IMAGE] = gym.spaces.Box(0, 255, (s, s, 3), np.uint8)
            spaces[C.DEPTH] = gym.spaces.Box(0, np.inf, (d, d), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        seed = self._seed if seed is None else seed
        self._seed = None  # the constructor's seed applies to the first reset only
        if seed is not None:
            self._env.seed(int(seed))  # placements come from env.np_random only (see _raw_env)
        self._env.reset()
        self._steps = 0
        # MetaWorld's reset_model moves fixtures through model.body_pos (drawer case, faucet, coffee
        # machine, peg box...) after its last mj_forward, so data.xpos, the cameras and the first 39-d
        # observation are stale until the first step. Recompute them (MetaWorld/DP3 keep the stale frame).
        mujoco.mj_forward(self._env.model, self._env.data)
        self._env._prev_obs = self._env._get_curr_obs_combined_no_goal()
        state = self._env._get_obs()
        return self._observe(state), {"success": False}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict[str, Any]]:
        # MetaWorld clips the xyz delta itself; we clip the gripper command too, as DP3's policies' outputs are.
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        state, reward, _, _, info = self._env.step(action)
        self._steps += 1
        info = {**info, "success": bool(info.get("success", 0.0))}
        truncated = self._steps >= self.task_spec.episode_length
        return self._observe(state), float(reward), False, truncated, info

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None
        self._env.close()

    # ------------------------------------------------------------------ observations
    def object_pose(self) -> np.ndarray:
        """(7,) world xyz + wxyz quaternion of `spec.object`, from MuJoCo (not the mixed-convention 39-d obs)."""
        data = self._env.data
        return np.concatenate([data.xpos[self._object_id], data.xquat[self._object_id]]).astype(np.float32)

    def agent_pos(self) -> np.ndarray:
        """DP3's 9-d robot state (metaworld_wrapper.get_robot_state)."""
        env = self._env
        return np.concatenate([env.get_endeff_pos(), env._get_site_pos("rightEndEffector"),
                               env._get_site_pos("leftEndEffector")]).astype(np.float32)

    def _observe(self, state: np.ndarray) -> dict[str, np.ndarray]:
        obs = {
            C.AGENT_POS: self.agent_pos(),
            C.FULL_STATE: np.asarray(state, dtype=np.float32),
            C.OBJECT_POSE: self.object_pose(),
        }
        if self._camera is not None:
            cam, data = self._camera, self._env.data
            cam.render(data)
            depth = cam.depth()
            points = cam.world_points(data, depth)
            obs[C.POINT_CLOUD] = sample_points(points, cam.rgb.reshape(-1, 3), self._crop_lo, self._crop_hi, self.num_points)
            # Images are stored top-down and upright; the cloud was built from the raw buffers.
            obs[C.DEPTH] = upright(depth)
            obs[C.IMAGE] = upright(cam.image())
        return obs

    @property
    def unwrapped_metaworld(self):
        """The bare SawyerXYZEnv (MuJoCo model and data: `.model`, `.data`)."""
        return self._env


def make_env(spec: TaskSpec, seed: int | None = None, *, num_points: int | None = None, image_size: int | None = None,
             render: bool = True, protocol: str = "mbabench") -> MetaWorldEnv:
    """Build the env of one MetaWorld task (contract: `mbabench.suites.base`)."""
    return MetaWorldEnv(spec, seed, num_points=num_points, image_size=image_size, render=render, protocol=protocol)
