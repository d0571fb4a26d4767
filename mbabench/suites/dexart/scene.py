"""The DexArt scene on SAPIEN 3: per-task constants, the table, the hand, the camera, the objects.

docs/dexart.md (upstream DexArt) with DP3's changes (docs/dexart.md#dp3s-changes). `DexArtScene` holds the
scene-building half of `env.DexArtEnv` (it is a base class of it, not used alone): it reads
`self.setting`, `self.render_obs`, `self.image_size`, `self.task`, `self._sapien` and `self.scene`
set by the env's `__init__`, and sets the robot, camera and object attributes the env's physics,
rewards and observations read.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np

from mbabench.errors import MbabenchError

from . import objects as O
from . import robot as R

TIMESTEP = 0.004  # 250 Hz physics (docs/dexart.md#scene-and-physics)
FRAME_SKIP = 10  # 0.04 s per env step, 25 Hz
CONTROL_DT = TIMESTEP * FRAME_SKIP
CONTACT_IMPULSE = 1e-2  # a contact counts at >= 1e-2 summed |impulse| (docs/dexart.md#contacts-states-and-rewards)
# The env's `protocol` values: "mbabench" and "dexart" keep upstream DexArt's success thresholds,
# "dp3" takes DP3's fork's relaxed ones and its bucket early stop (env.py).
PROTOCOLS = ("mbabench", "dexart", "dp3")


@dataclasses.dataclass(frozen=True)
class TaskSetting:
    """Per-task constants of docs/dexart.md#the-four-tasks (and docs/dexart.md#dp3s-changes)."""

    robot_base: tuple[float, float, float]  # world position of the robot base
    pedestal: tuple[tuple[float, float, float], tuple[float, float, float]] | None  # box centre, half size
    yaw: float  # object yaw at reset (rad) ...
    yaw_noise: float  # ... ± this (rad)
    pos_noise: float  # + U[0, pos_noise)^3 (m)
    reach_radius: float  # state 1 while palm-handle distance exceeds this
    min_fingers: int  # "firm contact": at least this many of thumb/index/middle/ring ...
    palm_needed: bool  # ... and the palm
    penalty: float  # w of the shared penalty terms (docs/dexart.md#penalty)
    success_upstream: float  # progress (openness for the faucet) threshold
    success_dp3: float
    lift_upstream: float = 0.0  # bucket: lift threshold
    lift_dp3: float = 0.0
    progress_margin: float = 0.0  # the -0.2 / -0.25 in the laptop/toilet progress denominator
    start_offset: float = 0.0  # start joint value = left + start_offset
    random_instance: bool = False  # laptop samples an instance, the others cycle
    palm_start: tuple[float, float, float] = (0.15, 0.0, 0.25)  # robot-base frame; our choice (DexArt's is unknown)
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
        # image-up = +z (docs/dexart.md#point-cloud-and-camera).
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


class DexArtScene:
    """Scene building of `DexArtEnv` (see the module docstring)."""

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
        # Table: half size (0.65, 0.65, 0.025), top at z = 0, friction 1 / 0.5 (docs/dexart.md#scene-and-physics).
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
        # DexArt compensates gravity with passive forces before every sub-step (docs/dexart.md#drives); switching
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
        # fovy 69.4°, near 0.1, far 10 (docs/dexart.md#point-cloud-and-camera); 84x84 as in DP3's fork.
        self.camera = self.scene.add_camera("instance_1", s, s, np.deg2rad(69.4), 0.1, 10.0)
        self._camera_base_pose = _camera_pose(self.setting, self._sapien)
        self.camera.entity.set_pose(self._camera_base_pose)

    def _load_instance(self, inst: O.ObjectInstance):
        if self.object is not None:
            self.scene.remove_articulation(self.object)
            # The scene's contact list still points at the removed links until the next step.
            self._contacts_stale = True
        loader = self.scene.create_urdf_loader()
        loader.fix_root_link = self.task != "bucket"  # the bucket is a free body (docs/dexart.md#the-four-tasks)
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
            self.joint_index = 0  # DexArt's laptop uses qpos[0] (docs/dexart.md#laptop)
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
        """DexArt's handle point for original meshes, in the moving link's frame (docs/dexart.md#contacts-states-and-rewards):
        the faucet's is the `switch` link's origin; the toilet's, with the lid at its default joint
        value, is its vertex of largest world x; the laptop's and the bucket's, at `middle`, are the
        x, z of the highest vertex. y is the mean y of the link's vertices except for the faucet."""
        if self.task == "faucet":
            return np.zeros(3)
        if self.task != "toilet":
            q = self.object.get_qpos()
            q[self.joint_index] = inst.middle
            self.object.set_qpos(q)
        v = self._link_vertices(self.moving_link)
        pose = self.moving_link.entity_pose
        world = v @ pose.to_transformation_matrix()[:3, :3].T + pose.p
        pick = v[np.argmax(world[:, 0] if self.task == "toilet" else world[:, 2])]
        return np.array([pick[0], v[:, 1].mean(), pick[2]])

    def _body_bottom(self) -> float:
        """Height of the bucket body's lowest collision vertex."""
        mat = self.body_link.entity_pose.to_transformation_matrix()
        return float(np.min(self._body_vertices @ mat[2, :3] + mat[2, 3]))


def _render_system():
    import sapien

    try:
        return sapien.render.RenderSystem()
    except RuntimeError as e:
        raise MbabenchError(
            "SAPIEN found no Vulkan device for rendering; on a CPU machine run scripts/install-vulkan.sh and "
            f"source scripts/env.sh (VK_ICD_FILENAMES), or pass render=False ({e})") from None
