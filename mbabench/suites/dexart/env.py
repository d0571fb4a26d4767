"""The four DexArt tasks on SAPIEN 3: scene, randomization, rewards, success, observations.

Follows docs/dexart.md §1-§5 (upstream DexArt) with DP3's fork changes under `protocol="dp3"`
(docs/protocol.md §1.3). Where we deviate, the comment says so and why. One `DexArtEnv` serves all
four tasks; the per-task facts live in `TASKS` below and in `objects.py`.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import gymnasium as gym
import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec

from . import objects as O
from . import robot as R

TIMESTEP = 0.004  # 250 Hz physics (docs/dexart.md §2)
FRAME_SKIP = 10  # 0.04 s per env step, 25 Hz
CONTROL_DT = TIMESTEP * FRAME_SKIP
CONTACT_IMPULSE = 1e-2  # a contact counts at >= 1e-2 summed |impulse| (docs/dexart.md §4)
PROTOCOLS = ("mbabench", "dexart", "dp3")


@dataclasses.dataclass(frozen=True)
class TaskSetting:
    """Per-task constants of docs/dexart.md §1 (and DP3's changes, §8.1)."""

    robot_base: tuple[float, float, float]  # world position of the robot base
    pedestal: tuple[tuple[float, float, float], tuple[float, float, float]] | None  # box centre, half size
    yaw: float  # object yaw at reset (rad) ...
    yaw_noise: float  # ... ± this (rad)
    pos_noise: float  # + U[0, pos_noise)^3 (m)
    reach_radius: float  # state 1 while palm-handle distance exceeds this
    min_fingers: int  # "firm contact": at least this many of thumb/index/middle/ring ...
    palm_needed: bool  # ... and the palm
    penalty: float  # w of the shared penalty terms (§4.5)
    success_upstream: float  # progress (openness for the faucet) threshold
    success_dp3: float
    lift_upstream: float = 0.0  # bucket: lift threshold
    lift_dp3: float = 0.0
    progress_margin: float = 0.0  # the -0.2 / -0.25 in the laptop/toilet progress denominator
    start_offset: float = 0.0  # start joint value = left + start_offset
    random_instance: bool = False  # laptop samples an instance, the others cycle
    palm_start: tuple[float, float, float] = (0.15, 0.0, 0.25)  # robot-base frame; our choice (§9.2 [open])
    camera: tuple = ("pose", (0.0, 1.0, 0.5))  # DexArt's instance_1 camera


TASKS = {
    "laptop": TaskSetting((-0.5, 0, 0), None, 0.0, np.deg2rad(60), 0.1, 0.2, 2, True, 0.01, 0.95, 0.8,
                          progress_margin=0.2, start_offset=0.2, random_instance=True, palm_start=(0.12, 0.0, 0.25)),
    "faucet": TaskSetting((-0.5, 0, 0), None, 0.0, np.deg2rad(90), 0.1, 0.2, 2, True, 0.01, 1.5, 1.2,
                          palm_start=(0.2, 0.0, 0.32),
                          camera=("look", (-0.3, 0.6, 0.4), (0.16, -0.7, -0.35), (-1.5, -2.0, 0.0))),
    "toilet": TaskSetting((-0.5, 0, 0.4), ((-0.5, 0, 0.2), (0.1, 0.2, 0.2)), -np.pi / 2, np.deg2rad(45), 0.2, 0.1, 2,
                          False, 0.005, 0.95, 0.95, progress_margin=0.25, start_offset=0.25, palm_start=(0.15, 0.0, 0.2)),
    "bucket": TaskSetting((-0.5, 0, 0.3), ((-0.5, 0, 0.15), (0.1, 0.2, 0.15)), np.pi, 0.0, 0.05, 0.2, 3, False, 0.1,
                          0.7, 0.7, lift_upstream=0.25, lift_dp3=0.15, palm_start=(0.2, 0.0, 0.2)),
}


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _camera_pose(setting: TaskSetting, sapien):
    """instance_1's pose: SAPIEN camera frame is x forward, y left, z up."""
    if setting.camera[0] == "pose":
        # DexArt: position (0, 1, 0.5), OpenCV euler (pi/2, pi, 0) -> looking along world -y, level,
        # image-up = +z (docs/dexart.md §5.2).
        forward, up = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
        pos = np.array(setting.camera[1])
    else:
        _, pos, look, right_hint = setting.camera
        pos, forward = np.array(pos), np.array(look) / np.linalg.norm(look)
        right = np.array(right_hint) - np.dot(right_hint, forward) * forward
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
    left = np.cross(up, forward)
    mat = np.eye(4)
    mat[:3, :3] = np.stack([forward, left, up], axis=1)
    mat[:3, 3] = pos
    return sapien.Pose(mat)


class DexArtEnv(gym.Env):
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
        self.spec_ = spec
        self.task = spec.name
        self.setting = TASKS[self.task]
        self.protocol = protocol
        self.render_obs = render
        self.num_points = num_points or spec.num_points
        self.image_size = image_size or spec.image_size
        self.horizon = spec.episode_length
        self.instances = O.instances(self.task, split)
        # DP3's fork relaxes laptop/faucet/bucket thresholds and ends bucket episodes at early_done
        # (docs/protocol.md §1.3). "mbabench" and "dexart" keep upstream DexArt's.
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
        self._rng = np.random.default_rng(seed)

        self.action_space = gym.spaces.Box(-1.0, 1.0, (spec.action_dim,), np.float32)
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
        self.observation_space = gym.spaces.Dict(spaces)

    # ------------------------------------------------------------------ scene
    def _material(self, static, dynamic, restitution):
        return self._sapien.physx.PhysxMaterial(static, dynamic, restitution)

    def _static_box(self, centre, half, rgb, name):
        b = self.scene.create_actor_builder()
        pose = self._sapien.Pose(list(centre))
        b.add_box_collision(pose=pose, half_size=list(half), material=self._material(1.0, 0.5, 0.01))
        if self.render_obs:
            b.add_box_visual(pose=pose, half_size=list(half), material=list(rgb) + [1.0])
        return b.build_static(name=name)

    def _build_static_scene(self):
        # Table: half size (0.65, 0.65, 0.025), top at z = 0, friction 1 / 0.5 (docs/dexart.md §2).
        # DexArt's room walls and table legs are visual context only; we skip them.
        self._static_box((0, 0, -0.025), (0.65, 0.65, 0.025), (0.55, 0.45, 0.35), "table")
        if self.setting.pedestal is not None:
            self._static_box(*self.setting.pedestal, (0.3, 0.3, 0.3), "pedestal")
        if self.render_obs:
            self.scene.set_ambient_light([0.4, 0.4, 0.4])
            self.scene.add_directional_light([-1, -1, -1], [0.5, 0.5, 0.5])
            self.scene.add_directional_light([0, 0, -1], [0.9, 0.8, 0.8])

    def _build_robot(self):
        sapien = self._sapien
        s = self.setting
        # Palm down (-z), fingers toward the object (+x): the hand's +z goes to world +x; flexion
        # curls toward the hand's +x, which then points down.
        path = R.hand_urdf(np.array(s.palm_start), (0.0, np.pi / 2, 0.0), visuals=self.render_obs)
        loader = self.scene.create_urdf_loader()
        loader.fix_root_link = True
        loader.set_material(*R.ROBOT_FRICTION)
        robot = loader.load(str(path))
        robot.set_root_pose(sapien.Pose(list(s.robot_base)))
        self.robot = robot
        self.robot_base = sapien.Pose(list(s.robot_base))
        self._robot_base_inv = self.robot_base.inv()
        self.links = {link.name: link for link in robot.get_links()}
        # DexArt compensates gravity with passive forces before every sub-step (§3.2); switching
        # gravity off on the hand links has the same effect on a fixed-root chain and costs nothing.
        for link in robot.get_links():
            link.disable_gravity = True
        for name in R.NO_SELF_COLLISION_LINKS:
            for shape in self.links[name].get_collision_shapes():
                shape.set_collision_groups(list(R.NO_SELF_COLLISION_GROUPS))
        joints = {j.name: j for j in robot.get_active_joints()}
        order = list(R.BASE_JOINTS) + list(R.FINGER_JOINTS)
        if [j.name for j in robot.get_active_joints()] != order:
            raise MbabenchError("unexpected Allegro joint order from the mani_skill URDF; check mani-skill==3.0.1")
        for name in R.BASE_JOINTS:
            joints[name].set_drive_properties(*R.BASE_DRIVE, mode="force")
        for name in R.FINGER_JOINTS:
            joints[name].set_drive_properties(*R.FINGER_DRIVE, mode="force")
        self.joints = [joints[n] for n in order]
        limits = robot.get_qlimits()
        self.finger_lo, self.finger_hi = limits[6:, 0].astype(np.float64), limits[6:, 1].astype(np.float64)
        self.init_qpos = np.concatenate([np.zeros(6), self.finger_lo]).astype(np.float32)
        self.palm = self.links[R.PALM_LINK]
        self._group_of = {}
        for g, names in enumerate(R.FINGER_GROUPS):
            for n in names:
                self._group_of[n] = g
        self._arm_links = set(R.ARM_LINKS)
        self._imagined = R.sample_imagined_points(np.random.default_rng(0))

    def _build_camera(self):
        self.camera = None
        if not self.render_obs:
            return
        s = self.image_size
        # fovy 69.4°, near 0.1, far 10 (docs/dexart.md §5.2); 84x84 as in DP3's fork.
        self.camera = self.scene.add_camera("instance_1", s, s, np.deg2rad(69.4), 0.1, 10.0)
        self._camera_base_pose = _camera_pose(self.setting, self._sapien)
        self.camera.entity.set_pose(self._camera_base_pose)

    def _load_instance(self, inst: O.ObjectInstance):
        if self.object is not None:
            self.scene.remove_articulation(self.object)
            # The scene's contact list still points at the removed links until the next step.
            self._contacts_stale = True
        loader = self.scene.create_urdf_loader()
        loader.fix_root_link = self.task != "bucket"  # the bucket is a free body (docs/dexart.md §1)
        loader.scale = inst.scale
        if self.task == "bucket":
            loader.set_material(1.0, 1.0, 0.1)
        for link, density in inst.densities.items():
            if link == "*":
                loader.set_density(density)
            else:
                loader.set_link_density(link, density)
        if inst.urdf_path:
            path = inst.urdf_path
            if not self.render_obs:
                text = re.sub(r"<visual>.*?</visual>", "", Path(path).read_text(), flags=re.S)
                path = str(Path(path).with_name(".mbabench_novis_mobility.urdf"))
                Path(path).write_text(text)
        else:
            text = inst.urdf if self.render_obs else re.sub(r"<visual>.*?</visual>", "", inst.urdf, flags=re.S)
            path = str(R._write_cached(text, inst.name + ("" if self.render_obs else "_novis")))
        obj = loader.load(path)
        self.object = obj
        self.instance = inst
        obj_joints = obj.get_active_joints()
        names = [j.name for j in obj_joints]
        if inst.joint:
            if inst.joint not in names:
                raise MbabenchError(f"{inst.name}: no joint {inst.joint!r} (has {', '.join(names)})")
            self.joint_index = names.index(inst.joint)
        else:
            self.joint_index = 0  # DexArt's laptop uses qpos[0] (docs/dexart.md §4.1)
        joint = obj_joints[self.joint_index]
        for j in obj_joints:
            j.set_friction(inst.joint_friction)
        links = {link.name: link for link in obj.get_links()}
        self.moving_link = links.get(inst.moving_link) or joint.child_link
        self.body_link = links.get(inst.body_link) or obj.get_links()[0]
        self.object_links = set(links)
        self.moving_name = self.moving_link.name
        self.body_name = self.body_link.name
        self._body_vertices = self._link_vertices(self.body_link)
        hp = np.asarray(inst.handle_point, dtype=np.float64)
        self.handle_local = hp if np.all(np.isfinite(hp)) else self._handle_from_vertices(joint, inst)

    @staticmethod
    def _link_vertices(link) -> np.ndarray:
        """(V, 3) collision vertices of a link in its own frame (box corners, convex-mesh vertices)."""
        verts = []
        for shape in link.get_collision_shapes():
            if hasattr(shape, "get_vertices"):  # convex meshes (PartNet-Mobility)
                v = shape.get_vertices() * shape.get_scale()
            elif hasattr(shape, "get_half_size"):  # boxes
                v = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * shape.get_half_size()
            else:
                continue
            local = shape.get_local_pose().to_transformation_matrix()
            verts.append(v @ local[:3, :3].T + local[:3, 3])
        return np.concatenate(verts) if verts else np.zeros((1, 3))

    def _handle_from_vertices(self, joint, inst) -> np.ndarray:
        """DexArt's handle point for original meshes: at `middle`, the x, z of the moving link's
        highest collision vertex and the mean y of its vertices, in the link frame (§4.1, §4.4)."""
        q = self.object.get_qpos()
        q[self.joint_index] = inst.middle
        self.object.set_qpos(q)
        v = self._link_vertices(self.moving_link)
        pose = self.moving_link.entity_pose
        world = v @ pose.to_transformation_matrix()[:3, :3].T + pose.p
        top = v[np.argmax(world[:, 2])]
        return np.array([top[0], v[:, 1].mean(), top[2]])

    def _body_bottom(self) -> float:
        """Height of the bucket body's lowest collision vertex."""
        mat = self.body_link.entity_pose.to_transformation_matrix()
        return float(np.min(self._body_vertices @ mat[2, :3] + mat[2, 3]))

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        rng = self._rng
        s = self.setting
        n = len(self.instances)
        # Laptop samples its instance, the others step through the list (docs/dexart.md §1); a
        # seeded reset starts the cycle at `seed mod n` so that seeded episodes are reproducible.
        if options and "instance" in options:
            index = int(options["instance"]) % n
        elif s.random_instance:
            index = int(rng.integers(n))
        else:
            self._cycle = (seed % n) if seed is not None else (self._cycle + 1) % n
            index = self._cycle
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
        # seeded generator (docs/dexart.md §4.7) so that a seed fixes the episode.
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
            # per euler angle, in the camera frame (docs/dexart.md §5.2).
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
            raise MbabenchError(f"{self.spec_.id}: action must have shape (22,), got {a.shape}")
        # docs/dexart.md §3.3: a[0:6] palm spatial velocity -> damped least squares -> PD targets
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
        # DexArt marks the time limit as a real terminal for SB3 (docs/dexart.md §4.6); gymnasium's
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
            self.progress = abs(self.joint_q)  # openness o = |q| in radians (docs/dexart.md §1)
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
        """Per-group flags against the moving link, body contacts, and arm contacts (docs/dexart.md §4)."""
        moving, body = np.zeros(5), np.zeros(5)
        impulse_moving, impulse_body = np.zeros(5), np.zeros(5)
        arm = 0.0
        for c in ([] if self._contacts_stale else self.scene.get_contacts()):
            n0, n1 = c.bodies[0].entity.name, c.bodies[1].entity.name
            for mine, other in ((n0, n1), (n1, n0)):
                if other not in self.object_links:
                    continue
                imp = sum(float(np.linalg.norm(p.impulse)) for p in c.points)
                if mine in self._arm_links and imp >= CONTACT_IMPULSE:
                    arm += 1
                g = self._group_of.get(mine)
                if g is None:
                    continue
                if other == self.moving_name:
                    impulse_moving[g] += imp
                elif other == self.body_name or self.task == "bucket":
                    impulse_body[g] += imp
        moving[:] = impulse_moving >= CONTACT_IMPULSE
        body[:] = impulse_body >= CONTACT_IMPULSE
        self.finger_contact, self.body_contact = moving, body
        self.arm_contact = arm  # a count (laptop-style: 0..#arm links), 1 link here

    # ------------------------------------------------------------------ rewards (docs/dexart.md §4)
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
        hand is -x; DexArt's `base_link` x axis is the back of the hand (docs/dexart.md §4.4).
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

    # ------------------------------------------------------------------ observations
    def _to_robot(self, pose):
        return self._robot_base_inv * pose

    @property
    def full_state_dim(self) -> int:
        return self.spec_.agent_pos_dim + 7 + 2 + 3 + 3 + 1 + 1 + 5 + 5 + 12 + 3

    def _agent_pos(self) -> np.ndarray:
        # docs/dexart.md §5.1: qpos 22, palm linear / angular velocity, palm position (world),
        # [bucket: z of the palm x axis], t / horizon.
        parts = [self.qpos, self.palm_lin_vel, self.palm_ang_vel, self.palm_pos]
        if self.task == "bucket":
            parts.append([self._palm_vector_z()])
        parts.append([self.t / self.horizon])
        return np.concatenate(parts).astype(np.float32)

    def _object_pose(self) -> np.ndarray:
        # protocol.md §5: the lid / handle link, the bucket body, in the robot-base frame.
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
        return np.concatenate([agent_pos, object_pose, [self.joint_q, self.joint_qd], handle, handle - palm,
                               [self.progress], [self.lift], self.finger_contact, self.body_contact, tips,
                               stage]).astype(np.float32)

    def _imagined_robot(self) -> np.ndarray:
        """(96, 7): the hand's sampled mesh points in the robot-base frame + one-hot 'hand' (§5.3)."""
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
        lo, hi = np.asarray(self.spec_.crop_min), np.asarray(self.spec_.crop_max)
        inside = np.all((xyz >= lo) & (xyz <= hi), axis=1)
        xyz, rgb = xyz[inside], rgb[inside]
        n = self.num_points
        if len(xyz) == 0:
            cloud = np.zeros((n, 6), dtype=np.float32)
        else:
            # Random subset without replacement, padded with the first kept index (docs/dexart.md
            # §5.2), then DexArt's multiplicative noise 1 + 0.005·N(0, 1) on xyz.
            idx = self._rng.permutation(len(xyz))[:n]
            if len(idx) < n:
                idx = np.concatenate([idx, np.full(n - len(idx), idx[0])])
            pts = xyz[idx] * (1.0 + 0.005 * self._rng.standard_normal((n, 3)))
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
            raise MbabenchError(f"{self.spec_.id}: video needs the env built with render=True")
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


def _render_system():
    import sapien

    try:
        return sapien.render.RenderSystem()
    except RuntimeError as e:
        raise MbabenchError(
            "SAPIEN found no Vulkan device for rendering; on a CPU machine run scripts/install-vulkan.sh and "
            f"source scripts/env.sh (VK_ICD_FILENAMES), or pass render=False ({e})") from None
