"""The DexArt observations: agent_pos, object_pose, the privileged full_state, the camera's point
cloud / image / depth and the imagined hand points (docs/dexart.md#observations, mbabench.suites.base).

`DexArtObservations` is the observation half of `env.DexArtEnv` (a base class of it, not used alone):
it reads the scene (`scene.DexArtScene`) and the state the env caches each step (`_update_cache`).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from mbabench import constants as C

from . import robot as R


# The privileged `full_state`, part by part (name, size; `agent_pos` has the task's agent_pos_dim):
# `full_state_dim` and the slices the scripted expert reads are both derived from this list.
FULL_STATE_PARTS = (
    ("agent_pos", None),
    ("object_pose", 7),  # = `object_pose`: the lid / handle link or bucket body, robot-base frame
    ("joint", 2),  # the task joint's q and q̇
    ("handle", 3),  # the handle point, robot-base frame
    ("handle_to_palm", 3),  # handle - palm
    ("progress", 1),
    ("lift", 1),
    ("finger_contact", 5),  # thumb, index, middle, ring, palm against the moving link
    ("body_contact", 5),  # the same groups against the object's body
    ("tips_to_handle", 12),  # thumb, index, middle, ring fingertips minus the handle point
    ("stage", 3),  # one-hot reward stage 1 / 2 / 3
)


def full_state_slices(agent_pos_dim: int) -> dict[str, slice]:
    """Where each part of `FULL_STATE_PARTS` lies in a full_state vector."""
    out, start = {}, 0
    for name, size in FULL_STATE_PARTS:
        size = agent_pos_dim if size is None else size
        out[name] = slice(start, start + size)
        start += size
    return out


def full_state_dim(agent_pos_dim: int) -> int:
    return sum(agent_pos_dim if size is None else size for _, size in FULL_STATE_PARTS)


class DexArtObservations:
    """Observations of `DexArtEnv` (see the module docstring)."""

    def _observation_space(self, render: bool) -> gym.spaces.Dict:
        spec = self.task_spec
        spaces = {
            C.AGENT_POS: gym.spaces.Box(-np.inf, np.inf, (spec.agent_pos_dim,), np.float32),
            C.OBJECT_POSE: gym.spaces.Box(-np.inf, np.inf, (7,), np.float32),
            C.FULL_STATE: gym.spaces.Box(-np.inf, np.inf, (self.full_state_dim,), np.float32),
        }
        if render:
            s = self.image_size
            spaces[C.POINT_CLOUD] = gym.spaces.Box(-np.inf, np.inf, (self.num_points, 6), np.float32)
            spaces[C.IMAGINED_ROBOT] = gym.spaces.Box(-np.inf, np.inf, (len(R.IMAGINED_LINKS) * R.POINTS_PER_LINK, 7), np.float32)
            spaces[C.IMAGE] = gym.spaces.Box(0, 255, (s, s, 3), np.uint8)
            spaces[C.DEPTH] = gym.spaces.Box(0, np.inf, (s, s), np.float32)
        return gym.spaces.Dict(spaces)

    def _to_robot(self, pose):
        return self._robot_base_inv * pose

    @property
    def full_state_dim(self) -> int:
        return full_state_dim(self.task_spec.agent_pos_dim)

    def _agent_pos(self) -> np.ndarray:
        # docs/dexart.md#robot-state: qpos 22, palm linear / angular velocity, palm position (world),
        # [bucket: z of the back-of-hand direction, env._palm_vector_z], t / horizon.
        parts = [self.qpos, self.palm_lin_vel, self.palm_ang_vel, self.palm_pos]
        if self.task == "bucket":
            parts.append([self._palm_vector_z()])
        parts.append([self.t / self.horizon])
        return np.concatenate(parts).astype(np.float32)

    def _object_pose(self) -> np.ndarray:
        # docs/protocol.md#object-poses: the lid / handle link, the bucket body, in the robot-base frame.
        link = self.body_link if self.task == "bucket" else self.moving_link
        pose = self._to_robot(link.entity_pose)
        return np.concatenate([pose.p, pose.q]).astype(np.float32)

    def _full_state(self, agent_pos, object_pose) -> np.ndarray:
        """The privileged state the PPO expert acts on: robot state plus what DexArt's point cloud
        shows the RL policy (object pose, joint, handle point), plus the cached contact flags."""
        base = np.asarray(self.robot_base.p)
        handle = self.handle_pos - base
        palm = self.palm_pos - base
        tips = np.concatenate([np.array(self.links[n].entity_pose.p) - self.handle_pos
                               for n in ("link_15.0_tip", "link_3.0_tip", "link_7.0_tip", "link_11.0_tip")])
        stage = np.eye(3)[self.stage - 1]
        parts = {"agent_pos": agent_pos, "object_pose": object_pose, "joint": [self.joint_q, self.joint_qd],
                 "handle": handle, "handle_to_palm": handle - palm, "progress": [self.progress], "lift": [self.lift],
                 "finger_contact": self.finger_contact, "body_contact": self.body_contact, "tips_to_handle": tips,
                 "stage": stage}
        return np.concatenate([parts[name] for name, _ in FULL_STATE_PARTS]).astype(np.float32)

    def _imagined_robot(self) -> np.ndarray:
        """(96, 7): the hand's sampled mesh points in the robot-base frame + one-hot 'hand' (docs/dexart.md#imagined-hand-points)."""
        out = []
        for name in R.IMAGINED_LINKS:
            mat = self._to_robot(self.links[name].entity_pose).to_transformation_matrix()
            out.append(self._imagined[name] @ mat[:3, :3].T + mat[:3, 3])
        xyz = np.concatenate(out)
        onehot = np.tile(np.array([0.0, 0.0, 1.0, 0.0]), (len(xyz), 1))
        return np.concatenate([xyz, onehot], axis=1).astype(np.float32)

    def _camera_obs(self) -> dict:
        self.scene.update_render()
        self.camera.take_picture()
        position = self.camera.get_picture("Position")  # (H, W, 4) OpenGL camera-space xyz
        colour = self.camera.get_picture("Color")  # (H, W, 4) float in [0, 1]
        image = np.clip(colour[..., :3] * 255, 0, 255).astype(np.uint8)
        depth = (-position[..., 2]).astype(np.float32)
        xyz = position[..., :3].reshape(-1, 3)
        rgb = image.reshape(-1, 3).astype(np.float32)
        keep = xyz[:, 2] < -0.05  # DexArt's artefact filter: drops empty pixels and anything < 5 cm
        xyz, rgb = xyz[keep], rgb[keep]
        cam_to_robot = self._robot_base_inv.to_transformation_matrix() @ self.camera.get_model_matrix()
        xyz = xyz @ cam_to_robot[:3, :3].T + cam_to_robot[:3, 3]
        lo, hi = np.asarray(self.task_spec.crop_min), np.asarray(self.task_spec.crop_max)
        inside = np.all((xyz >= lo) & (xyz <= hi), axis=1)
        xyz, rgb = xyz[inside], rgb[inside]
        n = self.num_points
        if len(xyz) == 0:
            cloud = np.zeros((n, 6), dtype=np.float32)
        else:
            # Random subset without replacement, padded with the first kept index (docs/dexart.md#point-cloud-and-camera),
            # then DexArt's multiplicative noise 1 + 0.005·N(0, 1) on xyz, one draw per point (each
            # point moves along its ray from the robot base, as upstream's pc_processing)
            idx = self._rng.permutation(len(xyz))[:n]
            if len(idx) < n:
                idx = np.concatenate([idx, np.full(n - len(idx), idx[0])])
            pts = xyz[idx] * (1.0 + 0.005 * self._rng.standard_normal((n, 1)))
            cloud = np.concatenate([pts, rgb[idx]], axis=1).astype(np.float32)
        return {C.POINT_CLOUD: cloud, C.IMAGE: image, C.DEPTH: depth}

    def _observation(self) -> dict:
        agent_pos = self._agent_pos()
        object_pose = self._object_pose()
        obs = {C.AGENT_POS: agent_pos, C.OBJECT_POSE: object_pose, C.FULL_STATE: self._full_state(agent_pos, object_pose)}
        if self.render_obs:
            obs.update(self._camera_obs())
            obs[C.IMAGINED_ROBOT] = self._imagined_robot()
        return obs

    def _info(self, success: bool) -> dict:
        return {"success": bool(success), "progress": float(self.progress), "stage": int(self.stage),
                "lift": float(self.lift), "instance": self.instance.name}
