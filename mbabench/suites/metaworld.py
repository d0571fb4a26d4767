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

Deviations from DP3 (docs/protocol.md#metaworld), each explained where it happens:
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

from typing import Any

import gymnasium as gym
import mujoco  # MUJOCO_GL (offscreen EGL) is set by mbabench/__init__.py, which runs before any import of this module
import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.suites.base import VideoFrame
from mbabench.suites.mujoco_base import MujocoSuiteEnv
from mbabench.suites.mujoco_camera import OffscreenCamera, crop_and_sample
from mbabench.tasks import TaskSpec

# DP3 moves corner2 closer to the table and sets the clip planes (docs/protocol.md#metaworld).
CAMERA_POS = (0.6, 0.295, 0.8)
ZNEAR, ZFAR = 0.1, 1.5  # fractions of model.stat.extent, as MuJoCo defines them
PROTOCOLS = ("mbabench",)


def keep_demo(step_infos: list[dict]) -> bool:
    """DP3's MetaWorld demo filter: the expert succeeded on at least 5 steps (docs/protocol.md#metaworld)."""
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


def downsample(rgb: np.ndarray, size: int) -> np.ndarray:
    """The 128x128 render area-downsampled to the `size` x `size` image DP sees.

    DP (image policy) sees 84x84 while the point cloud needs 128x128 depth. Downsampling the one
    128x128 render instead of rendering a second 84x84 pass costs 0.15 ms instead of ~7 ms and is
    anti-aliased (DP3 stored 128x128 `img`; its DP baseline resized to 84).
    """
    if rgb.shape[0] == size:
        return rgb
    import cv2

    return cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)


def upright(img: np.ndarray) -> np.ndarray:
    """corner2 frames as read from OpenGL, bottom-up and with corner2's 180° roll, turned upright.

    OpenGL rows are bottom-up (a vertical flip), and corner2 is rolled by 180° in the MetaWorld
    scene (another flip of both axes, docs/platform.md#mujoco-rendering-on-cpu), so upright = a horizontal flip.
    """
    return np.ascontiguousarray(img[:, ::-1])


class MetaWorldEnv(MujocoSuiteEnv):
    """One MetaWorld v3 task with DP3's observations and a seeded, 200-step episode."""

    video_clip = (ZNEAR, ZFAR)

    def __init__(self, spec: TaskSpec, seed: int | None = None, *, num_points: int | None = None,
                 image_size: int | None = None, render: bool = True, protocol: str = "mbabench"):
        if protocol not in PROTOCOLS:
            raise MbabenchError(f"unknown protocol {protocol!r} for MetaWorld; valid: {', '.join(PROTOCOLS)}")
        super().__init__()
        self.task_spec = spec
        self.num_points = num_points or spec.num_points
        self.image_size = image_size or spec.image_size
        self.render_enabled = render
        self._env = _raw_env(spec.env_id)
        model, data = self._env.model, self._env.data
        self._object_id = object_body_id(model, spec)
        self._crop_lo = np.asarray(spec.crop_min, dtype=np.float64)
        self._crop_hi = np.asarray(spec.crop_max, dtype=np.float64)
        if render:
            self._camera = OffscreenCamera(model, spec.camera, spec.depth_size, znear=ZNEAR, zfar=ZFAR)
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
        return self._observe(state, every_key=True), {"success": False}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict[str, Any]]:
        # MetaWorld clips the xyz delta itself; we clip the gripper command too, as DP3's policies' outputs are.
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        state, reward, _, _, info = self._env.step(action)
        self._steps += 1
        info = {**info, "success": bool(info.get("success", 0.0))}
        truncated = self._steps >= self.task_spec.episode_length
        return self._observe(state), float(reward), False, truncated, info

    def _close_simulator(self) -> None:
        self._env.close()

    def _video_view(self, rgb: np.ndarray, K: np.ndarray, T: np.ndarray) -> VideoFrame:
        """corner2 upright = the top-down frame turned by 180° (see `upright`): the camera rolled about its axis."""
        T = np.diag([-1.0, -1.0, 1.0, 1.0]) @ T
        return VideoFrame(upright(rgb), K, T)

    # ------------------------------------------------------------------ observations
    @property
    def model(self):
        return self._env.model

    @property
    def data(self):
        return self._env.data

    def agent_pos(self) -> np.ndarray:
        """DP3's 9-d robot state (metaworld_wrapper.get_robot_state)."""
        env = self._env
        return np.concatenate([env.get_endeff_pos(), env._get_site_pos("rightEndEffector"),
                               env._get_site_pos("leftEndEffector")]).astype(np.float32)

    def _observe(self, state: np.ndarray, every_key: bool = False) -> dict[str, np.ndarray]:
        obs = {
            C.AGENT_POS: self.agent_pos(),
            C.FULL_STATE: np.asarray(state, dtype=np.float32),
            C.OBJECT_POSE: self.object_pose(),  # from MuJoCo, not the mixed-convention 39-d obs
        }
        return self._with_camera_keys(obs, every_key)

    def _add_camera_keys(self, obs: dict, every_key: bool) -> None:
        cam = self._camera
        depth = cam.depth()
        if self._observed.wants(C.POINT_CLOUD, every_key):  # crop + FPS: 3-4 ms a frame, unread by image policies
            points = cam.world_points(self.data, depth)
            obs[C.POINT_CLOUD] = crop_and_sample(points, cam.rgb.reshape(-1, 3), self._crop_lo, self._crop_hi, self.num_points)
        # Images are stored top-down and upright; the cloud was built from the raw buffers.
        obs[C.DEPTH] = upright(depth)
        obs[C.IMAGE] = upright(downsample(cam.rgb, self.image_size))

    @property
    def unwrapped_metaworld(self):
        """The bare SawyerXYZEnv (MuJoCo model and data: `.model`, `.data`)."""
        return self._env


def make_env(spec: TaskSpec, seed: int | None = None, *, num_points: int | None = None, image_size: int | None = None,
             render: bool = True, protocol: str = "mbabench") -> MetaWorldEnv:
    """Build the env of one MetaWorld task (contract: `mbabench.suites.base`)."""
    return MetaWorldEnv(spec, seed, num_points=num_points, image_size=image_size, render=render, protocol=protocol)
