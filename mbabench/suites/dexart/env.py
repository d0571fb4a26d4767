"""The four DexArt tasks on SAPIEN 3: randomization, physics and control, rewards, success.

Follows docs/dexart.md (upstream DexArt) with DP3's fork changes under `protocol="dp3"`
(docs/protocol.md#dexart-in-dp3s-fork). Where we deviate, the comment says so and why. One `DexArtEnv` serves all
four tasks; the per-task facts live in `scene.TASKS` and in `objects.py`. The scene it builds
(table, hand, camera, objects) is `scene.DexArtScene`; what it observes is
`observations.DexArtObservations`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec

from . import objects as O
from . import robot as R
from .observations import DexArtObservations
from .scene import CONTACT_IMPULSE, CONTROL_DT, FRAME_SKIP, PROTOCOLS, TASKS, TIMESTEP, DexArtScene, _render_system, _yaw_quat


class DexArtEnv(DexArtScene, DexArtObservations, gym.Env):
    """One DexArt task. Observations follow `mbabench.suites.base`; see the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self, spec: TaskSpec, seed: int | None = None, *, num_points: int | None = None,
                 image_size: int | None = None, render: bool = True, protocol: str = "mbabench",
                 split: str = "seen"):
        import sapien

        if spec.name not in TASKS:
            raise MbabenchError(f"{spec.id}: not a DexArt task (expected one of {', '.join(TASKS)})")
        if protocol not in PROTOCOLS:
            raise MbabenchError(f"unknown protocol {protocol!r}; expected one of {', '.join(PROTOCOLS)}")
        self.task_spec = spec
        self.task = spec.name
        self.setting = TASKS[self.task]
        self.protocol = protocol
        self.render_obs = render
        self.num_points = num_points or spec.num_points
        self.image_size = image_size or spec.image_size
        self.horizon = spec.episode_length
        self.instances = O.instances(self.task, split)
        # DP3's fork relaxes laptop/faucet/bucket thresholds and ends bucket episodes at early_done
        # (docs/protocol.md#dexart-in-dp3s-fork). "mbabench" and "dexart" keep upstream DexArt's.
        dp3 = protocol == "dp3"
        self.success_threshold = self.setting.success_dp3 if dp3 else self.setting.success_upstream
        self.lift_threshold = self.setting.lift_dp3 if dp3 else self.setting.lift_upstream
        self.bucket_early_done = dp3

        self._sapien = sapien
        systems = [sapien.physx.PhysxCpuSystem()]
        if render:
            systems.append(_render_system())
        self.scene = sapien.Scene(systems)
        self.scene.set_timestep(TIMESTEP)
        self._build_static_scene()
        self._build_robot()
        self._build_camera()
        self.object = None
        self._contacts_stale = False
        self.instance: O.ObjectInstance | None = None
        self._cycle = -1
        # Set by an unseeded (dp3-protocol) evaluation before its reset: which of its episodes this env
        # runs. DP3 runs its 20 episodes in one env, which steps through the instances; a batch of fresh
        # envs would otherwise all start at instance 0 (mbabench.evaluate).
        self.episode_index: int | None = None
        self._rng = np.random.default_rng(seed)

        self.action_space = gym.spaces.Box(-1.0, 1.0, (spec.action_dim,), np.float32)
        self.observation_space = self._observation_space(render)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        rng = self._rng
        s = self.setting
        n = len(self.instances)
        # Laptop samples its instance, the others step through the list (docs/dexart.md#the-four-tasks); a
        # seeded reset starts the cycle at `seed mod n` so that seeded episodes are reproducible.
        if options and "instance" in options:
            index = int(options["instance"]) % n
        elif s.random_instance:
            index = int(rng.integers(n))
        else:
            if seed is not None:
                self._cycle = seed % n
            elif self.episode_index is not None:  # episode k of an unseeded evaluation: DP3's one env's k-th
                self._cycle = self.episode_index % n
            else:
                self._cycle = (self._cycle + 1) % n
            index = self._cycle
        self.episode_index = None
        inst = self.instances[index]
        if inst is not self.instance:
            self._load_instance(inst)
        # Robot back to its start state.
        self.robot.set_qpos(self.init_qpos)
        self.robot.set_qvel(np.zeros(22, dtype=np.float32))
        for j, q in zip(self.joints, self.init_qpos):
            j.set_drive_target(float(q))
            j.set_drive_velocity_target(0.0)
        # Object joints and pose. DexArt draws these from the global NumPy RNG; we use the env's
        # seeded generator (docs/dexart.md#reset-and-randomness) so that a seed fixes the episode.
        q = np.zeros(self.object.dof, dtype=np.float32)
        q[self.joint_index] = inst.left + s.start_offset
        self.object.set_qpos(q)
        self.object.set_qvel(np.zeros_like(q))
        pos = np.asarray(s.robot_base) + np.asarray(inst.offset) + rng.random(3) * s.pos_noise
        yaw = s.yaw + rng.uniform(-1, 1) * s.yaw_noise
        self.object.set_root_pose(self._sapien.Pose(pos, _yaw_quat(yaw)))
        if self.task == "bucket":
            self.object.set_root_linear_velocity(np.zeros(3))
            self.object.set_root_angular_velocity(np.zeros(3))
        if self.camera is not None:
            # DexArt's pc_noise camera jitter per reset: N(0, 0.015 m) position and N(0, 0.05 rad)
            # per euler angle, in the camera frame (docs/dexart.md#point-cloud-and-camera).
            from transforms3d.euler import euler2quat

            jitter = self._sapien.Pose(rng.normal(0, 0.015, 3), euler2quat(*rng.normal(0, 0.05, 3)))
            self.camera.entity.set_pose(self._camera_base_pose * jitter)
        if self.task == "bucket":
            # Let the free bucket settle (it spawns up to 5 cm high) before recording its height.
            for _ in range(FRAME_SKIP * 5):
                self.scene.step()
            self._contacts_stale = False
        self.t = 0
        # DexArt's Δh is the rise of the body link's origin. Our body frame sits at the bucket's
        # bottom centre, so tipping the bucket over raised it by up to a radius and PPO learned to
        # "succeed" by knocking the bucket on its side. We measure the rise of the body's lowest
        # collision vertex instead, which only a real lift moves.
        self.start_height = self._body_bottom()
        self.cartesian_error = 0.0
        self.palm_dz = 0.0
        self._update_cache()
        return self._observation(), self._info(False)

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if a.shape != (22,):
            raise MbabenchError(f"{self.task_spec.id}: action must have shape (22,), got {a.shape}")
        # docs/dexart.md#actions-and-inverse-kinematics: a[0:6] palm spatial velocity -> damped least squares -> PD targets
        # q + q̇·dt with velocity target q̇; a[6:22] absolute finger targets on the joint limits.
        qpos = self.robot.get_qpos().astype(np.float64)
        v = a[:6] * R.PALM_VELOCITY_LIMIT
        qd = R.palm_velocity_to_joint_velocity(v, qpos[3:6])
        base_target = qpos[:6] + qd * CONTROL_DT
        finger_target = R.recover(a[6:], self.finger_lo, self.finger_hi)
        for i, j in enumerate(self.joints):
            if i < 6:
                j.set_drive_target(float(base_target[i]))
                j.set_drive_velocity_target(float(qd[i]))
            else:
                j.set_drive_target(float(finger_target[i - 6]))
        palm_before = np.array(self.palm.entity_pose.p, dtype=np.float64)
        for _ in range(FRAME_SKIP):
            self.scene.step()
        self._contacts_stale = False
        palm_after = np.array(self.palm.entity_pose.p, dtype=np.float64)
        self.cartesian_error = float(np.linalg.norm(palm_after - palm_before - v[:3] * CONTROL_DT))
        self.palm_dz = float(palm_after[2] - palm_before[2])
        self.t += 1
        self._update_cache()
        reward = self._reward()
        success = self._success()
        terminated = self._early_done()
        truncated = self.t >= self.horizon and not terminated
        # DexArt marks the time limit as a real terminal for SB3 (docs/dexart.md#episode-end); gymnasium's
        # truncated flag lets SB3 bootstrap instead, the correct treatment of a time limit.
        return self._observation(), float(reward), bool(terminated), bool(truncated), self._info(success)

    # ------------------------------------------------------------------ cached state
    def _update_cache(self):
        inst = self.instance
        self.qpos = self.robot.get_qpos().astype(np.float64)
        self.qvel = self.robot.get_qvel().astype(np.float64)
        pose = self.palm.entity_pose
        self.palm_pos = np.array(pose.p, dtype=np.float64)
        self.palm_rot = pose.to_transformation_matrix()[:3, :3]
        self.palm_lin_vel = np.array(self.palm.get_linear_velocity(), dtype=np.float64)
        self.palm_ang_vel = np.array(self.palm.get_angular_velocity(), dtype=np.float64)
        lp = self.moving_link.entity_pose
        self.handle_pos = lp.to_transformation_matrix()[:3, :3] @ self.handle_local + np.array(lp.p)
        self.joint_q = float(self.object.get_qpos()[self.joint_index])
        self.joint_qd = float(self.object.get_qvel()[self.joint_index])
        s = self.setting
        if self.task == "faucet":
            self.progress = abs(self.joint_q)  # openness o = |q| in radians (docs/dexart.md#the-four-tasks)
        else:
            span = abs(inst.left - inst.middle) - s.progress_margin
            self.progress = 1.0 - abs(self.joint_q - inst.middle) / span
        self.lift = max(self._body_bottom() - self.start_height, 0.0)
        self._contacts()
        fingers = int(self.finger_contact[:4].sum())
        firm = fingers >= s.min_fingers and (self.finger_contact[4] or not s.palm_needed)
        self.firm_contact = bool(firm)
        self.dist = float(np.linalg.norm(self.palm_pos - self.handle_pos))
        if self.dist > s.reach_radius:
            self.stage = 1
        elif not firm or (self.task == "bucket" and self.progress < 0.5):
            self.stage = 2
        else:
            self.stage = 3

    def _contacts(self):
        """Per-group flags against the moving link, body contacts, and arm contacts (docs/dexart.md#contacts-states-and-rewards)."""
        moving, body = np.zeros(5), np.zeros(5)
        arm_links: set[str] = set()
        for c in ([] if self._contacts_stale else self.scene.get_contacts()):
            # DexArt's rule, per contact: the summed absolute impulse over its points >= 1e-2. SAPIEN 3
            # reports one contact per pair of collision shapes, so a link is counted once, not per shape.
            if sum(float(np.abs(p.impulse).sum()) for p in c.points) < CONTACT_IMPULSE:
                continue
            n0, n1 = c.bodies[0].entity.name, c.bodies[1].entity.name
            for mine, other in ((n0, n1), (n1, n0)):
                if other not in self.object_links:
                    continue
                if mine in self._arm_links:
                    arm_links.add(mine)
                g = self._group_of.get(mine)
                if g is None:
                    continue
                if other == self.moving_name:
                    moving[g] = 1.0
                elif other == self.body_name or self.task == "bucket":
                    body[g] = 1.0
        self.finger_contact, self.body_contact = moving, body
        self.arm_contact = float(len(arm_links))  # arm links touching the object (laptop-style count; 1 link here)

    # ------------------------------------------------------------------ rewards (docs/dexart.md#contacts-states-and-rewards)
    def _penalty(self) -> float:
        p_act = 0.01 * float(np.sum(np.clip(self.qvel, -1, 1) ** 2))
        p_ctrl = 1000.0 * self.cartesian_error**2
        return self.setting.penalty * (p_act + p_ctrl)

    def _reward(self) -> float:
        p, stage = self.progress, self.stage
        if self.task == "bucket":
            palm_vector_z = self._palm_vector_z()
            r = 0.2 * palm_vector_z - 0.2 * self.body_contact.sum() / 5
            if stage == 1:
                r = -0.1 * min(self.dist, 0.5)
            else:
                touched = self.finger_contact.sum() / 5
                r += 0.2 * float(self.finger_contact[:4].sum() >= 3) - 0.1 * float(self.arm_contact > 0)
                r += 0.5 * p + 0.2 * p * touched
                if stage == 2:
                    r -= 0.01 * float(np.linalg.norm(self.body_link.get_linear_velocity()))
                    r -= 0.01 * float(np.linalg.norm(self.body_link.get_angular_velocity()))
                elif self.lift < 0.3:
                    r += 100.0 * self.palm_dz + 10.0 * self.lift / 0.3
            return r - self._penalty()
        if stage == 1:
            r = -0.1 * min(self.dist, 0.5)
        else:
            r = 0.2 * float(self.firm_contact) - 0.1 * self.arm_contact
            if stage == 3:
                r += 1.0 * p
        if stage < 3 and self.task != "faucet" and p < 0:
            r += 0.5 * p
        if self._success():
            r += (self.horizon - self.t) * 1.2 * p  # success bonus; the episode then ends
        return r - self._penalty()

    def _palm_vector_z(self) -> float:
        """z of the back-of-hand direction: DexArt's 0.2·palm_vector_z favours a palm-down hand.

        In the MS3 Allegro the palm faces the hand's +x (fingers curl that way), so the back of the
        hand is -x; DexArt's `base_link` x axis is the back of the hand (docs/dexart.md#bucket).
        """
        return float(-self.palm_rot[2, 0])

    def _success(self) -> bool:
        if self.task == "bucket":
            return self.progress > self.success_threshold and self.lift > self.lift_threshold
        return self.progress > self.success_threshold and self.stage == 3

    def _early_done(self) -> bool:
        if self.task == "bucket":
            return self.bucket_early_done and self.progress > 0.9 and self.stage == 3 and self.lift > 0.3
        return self._success()

    # ------------------------------------------------------------------ helpers for tests and tools
    def set_joint(self, value: float) -> None:
        """Put the moving joint at `value` and refresh the cached state (tests, debugging)."""
        q = self.object.get_qpos()
        q[self.joint_index] = value
        self.object.set_qpos(q)
        self._update_cache()

    def video_frame(self, size: int = 256):
        """instance_1 at `size` x `size` (a second camera at the first one's jittered pose), with the
        matrices that project robot-base-frame points (the point-cloud and object-pose frame) into it."""
        from mbabench.suites.base import VideoFrame

        if self.camera is None:
            raise MbabenchError(f"{self.task_spec.id}: video needs the env built with render=True")
        cam = getattr(self, "_video_camera", None)
        if cam is None or cam.get_width() != size:
            cam = self._video_camera = self.scene.add_camera("video", size, size, np.deg2rad(69.4), 0.1, 10.0)
        cam.entity.set_pose(self.camera.entity.get_pose())
        self.scene.update_render()
        cam.take_picture()
        rgb = np.clip(cam.get_picture("Color")[..., :3] * 255, 0, 255).astype(np.uint8)
        robot_to_world = np.linalg.inv(self._robot_base_inv.to_transformation_matrix())
        extrinsics = np.eye(4)
        extrinsics[:3] = np.asarray(cam.get_extrinsic_matrix()) @ robot_to_world
        return VideoFrame(rgb, np.asarray(cam.get_intrinsic_matrix(), dtype=np.float64), extrinsics)

    def close(self):
        self.object = None
        self._video_camera = None
        self.scene = None
