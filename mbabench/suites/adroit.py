"""Adroit (hammer, door, pen) on gymnasium-robotics 1.4.2 + mujoco 3, with DP3's observations and task semantics.

DP3 (and the VRL3 expert it used) ran the mj_envs **v0** tasks on mujoco-py 2.1; we run the
gymnasium-robotics **v1** ports and put the v0 semantics back where they differ
(docs/vrl3.md#from-v0-to-gymnasium-robotics-v1, docs/protocol.md#adroit). Every difference, and what this
module does about it:

* Cameras. The v0 XMLs add a downward `top` camera to hammer (pos (0,0,1.1)) and door (pos (0,0,1.5)),
  euler (0,0,3.14); v1 has none. We add it to the model at load time (`mujoco.MjSpec`, before the
  env builds its actuators), so DP3's viewpoints are back. Pen uses `vil_camera`, which v1 moved to
  (0,-1.2,1.2): we move it back to v0's (0,-0.8,0.8), same orientation.
* Pen rendering: v1 draws the pen cylinder with alpha 0.6, v0 with 1. We set alpha 1.
* Episode length: v1 pen runs 200 raw steps, v0 100. We drive the unwrapped env ourselves and
  truncate after `spec.episode_length` policy steps (100/100/50 = 200/200/100 raw steps at repeat 2).
* Pen termination: v0 ends the episode when the pen falls (pen z < 0.075); v1 never terminates.
  We terminate (terminated=True, so a TD learner sees a true terminal).
* Success per raw step: v1 uses door θ >= 1.35 and pen (dist < 0.075 and cos > 0.95). We recompute
  v0's flags from the simulator: door θ > 1.4, hammer ‖nail − goal‖ < 0.01, pen cos > 0.95 only.
* Reward: v1's sparse reward is 10/−0.1 and its dense rewards differ from v0 (palm-distance sign). We
  return v0's sparse rewards (docs/vrl3.md#rewards-and-goal-flags), summed over the action repeat and rescaled by VRL3's
  1/100, 1/20, 1/50, because that is what the VRL3 expert was trained on. Policies never see rewards.
* Image orientation: mujoco-py gave VRL3/DP3 an upside-down buffer; `mujoco.Renderer` returns an
  upright image, which we keep (we retrain the expert, so bit-exact images do not matter).
* Point-cloud frame: DP3 transforms hammer/door camera points by Rx(45°) and a +1 z offset and crops
  z > −0.099 / −0.499 (pen: no transform, z > −0.79); that transform belongs to mujoco-py's
  camera conventions and is not recoverable exactly. We back-project depth into the **MuJoCo world
  frame** and crop there with bounds chosen to the same effect (drop the table/floor, keep hand and
  objects; tasks.yaml). The object pose is read in the same world frame, so the two agree exactly.
* Pen demos: DP3 records pen demos for 100 policy steps, the second half at action repeat 1 after the
  v0 time limit (docs/protocol.md#adroit). We record 50 steps at a constant repeat of 2, like evaluation.
* Reset randomness: mj_envs seeds from OS entropy (irreproducible); we seed through gymnasium.
  DP3's generator also builds a fresh env per demo; we reuse one env with seeded resets.
* Simulator: mujoco 3.3 instead of MuJoCo 2.1; contact details can differ slightly.

Scoring. `info["success"]` is the v0 goal flag after the policy step (its last raw sub-step).
`info["goal_achieved_substeps"]` counts raw sub-steps with the goal achieved (0-2), which VRL3's
evaluation (> 25 / > 25 / > 20 per episode) and DP3's demo filter (`keep_demo`, >= 10) sum.
`info["episode_score"]` is the score the episode gets if it ends now: under `protocol="dp3"` the mean of
the last two policy-step flags (DP3's runner keeps the last 2 infos of its MultiStepWrapper, so an
episode scores 0, 0.5 or 1, docs/protocol.md#adroit); under the default `protocol="mbabench"` the plain flag
at this step (end-of-episode success, 0 or 1). `mbabench.evaluate` computes the same from the
per-step `success` flags. (Reading DP3's runner, each kept info carries the flag of its step's last
raw sub-step; reading the two flags as the two raw sub-steps of the final policy step instead differs
only when the goal flips inside that step.)
"""

from __future__ import annotations

import dataclasses
from collections import deque
from functools import lru_cache

import gymnasium as gym
import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec
from mbabench.suites.mujoco_base import MujocoSuiteEnv
from mbabench.suites.mujoco_camera import OffscreenCamera, crop_and_sample

PROTOCOLS = ("mbabench", "dp3")
# DP3's demo filter: keep an episode whose goal was achieved on at least this many raw sub-steps.
MIN_GOAL_SUBSTEPS = 10
# The pen fell off the hand: Adroit's v0 pen env ends the episode below this height (docs/protocol.md#adroit).
PEN_DROP_Z = 0.075


@dataclasses.dataclass(frozen=True)
class _Task:
    """What differs per Adroit task, beyond tasks.yaml: the v1 env class, qpos slice, v0 semantics."""

    env_class: str
    hand_qpos: slice  # the 24 hand joints inside the full qpos (VRL3's observation_sensor)
    reward_scale: float  # VRL3's reward rescale: 1 / max sparse reward per raw step
    camera_pos: tuple[float, float, float]  # v0's pose for `spec.camera` (the camera is added if v1 lacks it)
    camera_quat: tuple[float, float, float, float]  # wxyz


_HALF_TURN_Z = (float(np.cos(3.14 / 2)), 0.0, 0.0, float(np.sin(3.14 / 2)))  # euler (0, 0, 3.14), as v0's XML
_TASKS = {
    "hammer": _Task("AdroitHandHammerEnv", slice(2, -7), 1 / 100, (0.0, 0.0, 1.1), _HALF_TURN_Z),
    "door": _Task("AdroitHandDoorEnv", slice(4, -2), 1 / 20, (0.0, 0.0, 1.5), _HALF_TURN_Z),
    "pen": _Task("AdroitHandPenEnv", slice(0, -6), 1 / 50, (0.0, -0.8, 0.8), (0.92388, 0.382683, 0.0, 0.0)),
}


# The model value each task's reset randomises, as gymnasium-robotics' get_env_state names it.
_SIM_EXTRA = {"hammer": "board_pos", "door": "door_body_pos", "pen": "desired_orien"}


def set_sim_state(sim, name: str, state: np.ndarray) -> None:
    """Put a gymnasium-robotics Adroit env (`AdroitEnv.sim`) in the state `AdroitEnv.sim_state` returned."""
    nq, nv = sim.model.nq, sim.model.nv
    extra = state[nq + nv:]
    if name == "door":
        sim.model.body_pos[sim.door_body_id] = extra
    elif name == "hammer":
        sim.model.body_pos[sim.target_body_id] = extra
    else:
        sim.model.body_quat[sim.target_obj_body_id] = extra
    sim.set_state(state[:nq], state[nq:nq + nv])  # (set_env_state would also ask for hammer's target_pos)


def _task(spec: TaskSpec) -> _Task:
    if spec.name not in _TASKS:
        raise MbabenchError(f"{spec.id}: not an Adroit task (known: {', '.join(_TASKS)})")
    return _TASKS[spec.name]


@lru_cache(maxsize=None)
def _v0_env_class(spec: TaskSpec):
    """The gymnasium-robotics v1 env class with its model edited back to v0's cameras (and pen alpha)."""
    import mujoco
    from gymnasium_robotics.envs.adroit_hand import AdroitHandDoorEnv, AdroitHandHammerEnv, AdroitHandPenEnv

    base = {"AdroitHandHammerEnv": AdroitHandHammerEnv, "AdroitHandDoorEnv": AdroitHandDoorEnv,
            "AdroitHandPenEnv": AdroitHandPenEnv}[_task(spec).env_class]
    task = _task(spec)

    def _initialize_simulation(self):
        # Same as gymnasium's MujocoEnv, but through MjSpec so the camera can be added before compiling;
        # the env's __init__ then tunes actuators on this model as usual.
        mj_spec = mujoco.MjSpec.from_file(self.fullpath)
        cam = mj_spec.camera(spec.camera)
        if cam is None:
            cam = mj_spec.worldbody.add_camera(name=spec.camera)
        cam.pos = task.camera_pos
        cam.quat = task.camera_quat
        if spec.name == "pen":
            mj_spec.geom("pen").rgba[3] = 1.0  # v0 draws the pen opaque
        model = mj_spec.compile()
        model.vis.quality.offsamples = 0  # no MSAA: ~10x cheaper on llvmpipe (docs/platform.md#mujoco-rendering-on-cpu)
        return model, mujoco.MjData(model)

    return type(f"{base.__name__}V0Camera", (base,), {"_initialize_simulation": _initialize_simulation})


class AdroitEnv(MujocoSuiteEnv):
    """One Adroit task with DP3's observation dict, action repeat and v0 success (see the module docstring)."""

    def __init__(self, spec: TaskSpec, *, num_points: int | None = None, image_size: int | None = None,
                 render: bool = True, point_cloud: bool = True, protocol: str = "mbabench"):
        if protocol not in PROTOCOLS:
            raise MbabenchError(f"unknown protocol {protocol!r}; expected one of {', '.join(PROTOCOLS)}")
        super().__init__()
        self.task_spec = spec
        self.task = _task(spec)
        self.protocol = protocol
        self.num_points = num_points or spec.num_points
        self.image_size = image_size or spec.image_size
        self.render_images = render
        self.with_point_cloud = render and point_cloud
        self.sim = _v0_env_class(spec)(reward_type="sparse")
        self.model, self.data = self.sim.model, self.sim.data
        self._object_id = self.model.body(spec.object).id
        self._camera = OffscreenCamera(self.model, spec.camera, self.image_size) if render else None
        if self.with_point_cloud and spec.depth_size != self.image_size:
            # One render pass gives colours and depth; DP3's Adroit uses 84x84 for both.
            raise MbabenchError(f"{spec.id}: depth_size {spec.depth_size} must equal image_size {self.image_size}")
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(spec.action_dim,), dtype=np.float32)
        self.observation_space = self._obs_space()
        self._steps = 0
        self._recent = deque(maxlen=2)  # the last two policy-step success flags (DP3 scoring)

    # ------------------------------------------------------------------ spaces and observations
    def _obs_space(self) -> gym.spaces.Dict:
        inf = np.inf
        s = self.image_size
        space = {
            C.AGENT_POS: gym.spaces.Box(-inf, inf, (self.task_spec.agent_pos_dim,), np.float32),
            C.OBJECT_POSE: gym.spaces.Box(-inf, inf, (7,), np.float32),
            C.FULL_STATE: gym.spaces.Box(-inf, inf, self.sim.observation_space.shape, np.float32),
            C.SIM_STATE: gym.spaces.Box(-inf, inf, self.sim_state().shape, np.float64),
        }
        if self.render_images:
            space[C.IMAGE] = gym.spaces.Box(0, 255, (s, s, 3), np.uint8)
        if self.with_point_cloud:
            space[C.POINT_CLOUD] = gym.spaces.Box(-inf, inf, (self.num_points, 6), np.float32)
            space[C.DEPTH] = gym.spaces.Box(0, inf, (s, s), np.float32)
        return gym.spaces.Dict(space)

    def sim_state(self) -> np.ndarray:
        """qpos, qvel and the reset's randomised model values (door frame position, hammer board position,
        pen target quaternion): everything `set_sim_state` needs to put a copy of the env in this state."""
        state = self.sim.get_env_state()
        return np.concatenate([state["qpos"], state["qvel"], state[_SIM_EXTRA[self.task_spec.name]]]).astype(np.float64)

    def _obs(self, every_key: bool = False) -> dict:
        d = self.data
        obs = {
            C.AGENT_POS: d.qpos[self.task.hand_qpos].astype(np.float32),
            C.OBJECT_POSE: self.object_pose(),
            C.FULL_STATE: self.sim._get_obs().astype(np.float32),
            C.SIM_STATE: self.sim_state(),
        }
        return self._with_camera_keys(obs, every_key)

    def _add_camera_keys(self, obs: dict, every_key: bool) -> None:
        cam = self._camera
        obs[C.IMAGE] = cam.rgb[::-1].copy()  # OpenGL's bottom-up rows -> upright
        if not self.with_point_cloud:
            return
        depth = cam.depth()
        obs[C.DEPTH] = depth[::-1].copy()
        if self._observed.wants(C.POINT_CLOUD, every_key):  # crop + FPS, unread by image policies
            world = cam.world_points(self.data, depth).reshape(cam.size, cam.size, 3)[::-1]  # rows top-down like the image
            obs[C.POINT_CLOUD] = crop_and_sample(world.reshape(-1, 3), obs[C.IMAGE].reshape(-1, 3).astype(np.float32),
                                                 self.task_spec.crop_min, self.task_spec.crop_max, self.num_points)

    # ------------------------------------------------------------------ v0 task semantics
    def _goal_and_reward(self) -> tuple[bool, float]:
        """v0's per-raw-step goal flag and sparse reward (docs/vrl3.md#rewards-and-goal-flags), from the simulator state."""
        d, sim = self.data, self.sim
        name = self.task_spec.name
        if name == "hammer":
            dist = float(np.linalg.norm(d.site_xpos[sim.target_obj_site_id] - d.site_xpos[sim.goal_site_id]))
            return dist < 0.01, -10.0 * dist + 25.0 * (dist < 0.02) + 75.0 * (dist < 0.01)
        if name == "door":
            theta = float(d.qpos[sim.door_hinge_addrs])
            reward = -0.1 * (theta - 1.57) ** 2 + 2.0 * (theta > 0.2) + 8.0 * (theta > 1.0) + 10.0 * (theta > 1.35)
            return theta > 1.4, reward
        # pen: v0's goal flag ignores the position; its sparse reward does not.
        obj_axis = (d.site_xpos[sim.obj_t_site_id] - d.site_xpos[sim.obj_b_site_id]) / sim.pen_length
        tar_axis = (d.site_xpos[sim.tar_t_site_id] - d.site_xpos[sim.tar_b_site_id]) / sim.tar_length
        cos = float(obj_axis @ tar_axis)
        dist = float(np.linalg.norm(d.xpos[sim.obj_body_id] - d.site_xpos[sim.eps_ball_site_id]))
        return cos > 0.95, 50.0 * (dist < 0.075 and cos > 0.95)

    def _pen_dropped(self) -> bool:
        return self.task_spec.name == "pen" and float(self.data.xpos[self._object_id][2]) < PEN_DROP_Z

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.sim.reset(seed=seed, options=options)
        self._steps = 0
        self._recent.clear()
        return self._obs(every_key=True), {"success": False, "goal_achieved_substeps": 0, "episode_score": 0.0}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.task_spec.action_dim,):
            raise MbabenchError(f"{self.task_spec.id}: action of shape {action.shape}, expected ({self.task_spec.action_dim},)")
        reward, substeps, goal, terminated = 0.0, 0, False, False
        for _ in range(self.task_spec.action_repeat):
            self.sim.step(action)  # clips to [-1, 1] and maps to actuator ranges, frame_skip 5
            goal, r = self._goal_and_reward()
            reward += r * self.task.reward_scale
            substeps += int(goal)
            if self._pen_dropped():
                terminated = True  # v0 returns done here; the repeat loop stops early
                break
        self._steps += 1
        self._recent.append(goal)
        truncated = not terminated and self._steps >= self.task_spec.episode_length
        score = float(np.mean(self._recent)) if self.protocol == "dp3" else float(goal)
        info = {"success": bool(goal), "goal_achieved_substeps": substeps, "episode_score": score}
        return self._obs(), float(reward), terminated, truncated, info

    def get_env_state(self) -> dict:
        return self.sim.get_env_state()

    def _close_simulator(self) -> None:
        self.sim.close()


def make_env(spec: TaskSpec, seed: int | None = None, *, num_points: int | None = None, image_size: int | None = None,
             render: bool = True, protocol: str = "mbabench", point_cloud: bool = True) -> AdroitEnv:
    """The suite contract (`mbabench.suites.base`); `point_cloud=False` keeps the image but skips depth/FPS
    (what the VRL3 expert needs while training)."""
    env = AdroitEnv(spec, num_points=num_points, image_size=image_size, render=render, point_cloud=point_cloud,
                    protocol=protocol)
    if seed is not None:
        env.reset(seed=seed)
    return env


def keep_demo(step_infos: list[dict]) -> bool:
    """DP3's Adroit demo filter: the goal was achieved on >= 10 raw sub-steps over the episode (docs/protocol.md#adroit)."""
    return sum(int(i.get("goal_achieved_substeps", 0)) for i in step_infos) >= MIN_GOAL_SUBSTEPS


def goal_substeps(step_infos: list[dict]) -> int:
    """Raw sub-steps with the goal achieved over an episode (VRL3's success statistic)."""
    return sum(int(i.get("goal_achieved_substeps", 0)) for i in step_infos)
