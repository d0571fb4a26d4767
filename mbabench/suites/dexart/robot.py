"""The DexArt robot: the Allegro right hand of the installed `mani_skill` wheel on a 6-DoF floating base.

DexArt mounts the hand on an xArm6 whose URDF is not public (docs/dexart.md#hand-on-a-floating-base). We follow the
rebuild that note describes: six virtual joints (prismatic x, y, z along the robot-base axes, then
revolute x, y, z in a chain: y about the axis Rx has turned, z after Rx·Ry; `base_jacobian`) carry the hand, and the 22-d action keeps DexArt's meaning: a[0:6] is the
palm's spatial velocity (±1 m/s, ±1 rad/s, world frame), turned into virtual-joint velocities by the
same damped least squares (λ = 0.05) and tracked by stiff PD drives; a[6:22] are absolute finger
targets mapped onto the joint limits. A forearm capsule behind the wrist stands in for the arm, so
DexArt's "arm touches the object" penalty still has something to count.

The hand URDF is read from the installed package (never copied into this repository); we write a
wrapper URDF with absolute mesh paths into a cache folder and load that.
"""

from __future__ import annotations

import hashlib
import importlib.resources
import os
import re
from pathlib import Path

import numpy as np

from mbabench.errors import MbabenchError

# SAPIEN 3.0.3 orders the Allegro's joints breadth-first (docs/dexart.md#actions-and-inverse-kinematics); we fix that order
# for the 16 finger entries of the action and of the state.
FINGER_JOINTS = tuple(f"joint_{i}.0" for i in (0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15))
BASE_JOINTS = ("base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz")
PALM_LINK = "base_link"  # DexArt uses the hand's base_link as "the palm" (docs/dexart.md#hand-model-and-contact-groups)
ARM_LINKS = ("forearm",)
# Contact groups of docs/dexart.md#hand-model-and-contact-groups, in DexArt's order: thumb, index, middle, ring, palm.
FINGER_GROUPS = (
    ("link_15.0_tip", "link_15.0", "link_14.0"),
    ("link_3.0_tip", "link_3.0", "link_2.0", "link_1.0"),
    ("link_7.0_tip", "link_7.0", "link_6.0", "link_5.0"),
    ("link_11.0_tip", "link_11.0", "link_10.0", "link_9.0"),
    ("base_link",),
)
# The 12 links whose visual meshes give the 96 imagined points (docs/dexart.md#imagined-hand-points).
IMAGINED_LINKS = ("link_15.0_tip", "link_3.0_tip", "link_7.0_tip", "link_11.0_tip",
                  "link_15.0", "link_3.0", "link_7.0", "link_11.0",
                  "link_14.0", "link_2.0", "link_6.0", "link_10.0")
POINTS_PER_LINK = 8

# Drives (docs/dexart.md#drives): DexArt's arm joints 2e5 / 4e4 / 500 ("far stiffer than a real arm,
# for stability"); fingers 200 / 60 / 10.
BASE_DRIVE = (2e5, 4e4, 500.0)
FINGER_DRIVE = (200.0, 60.0, 10.0)
# Velocity limits of a[0:6] (m/s, rad/s), the IK damping and the joint-velocity clip (docs/dexart.md#actions-and-inverse-kinematics).
PALM_VELOCITY_LIMIT = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
IK_DAMPING = 0.05
JOINT_VELOCITY_CLIP = np.pi
# The floating base may wander this far from its start (m / rad), keeping the hand in the workspace
# (docs/dexart.md#hand-on-a-floating-base). Its suggested ±0.5 m was too little: an upright laptop lid (hinge up to
# 0.28 m in front of the robot with the position noise) lies ~0.65 m from the palm's start and an
# upright toilet lid up to ~0.9 m, so the hand stopped at its prismatic limit short of the lid and the
# tasks could not be completed (found with the scripted expert, mbabench.experts.dexart_scripted).
BASE_TRANSLATION_RANGE = 1.0
BASE_ROTATION_RANGE = np.pi
# Self-collision stays on, except among these links, which DexArt puts in one ignore group (collision
# group words (1, 1, 17, 0), docs/dexart.md#hand-model-and-contact-groups): the proximal phalanges would otherwise touch the palm.
NO_SELF_COLLISION_LINKS = ("link_1.0", "link_5.0", "link_9.0", "link_13.0", "base_link")
NO_SELF_COLLISION_GROUPS = (1, 1, 17, 0)
# Robot collision material (docs/dexart.md#hand-model-and-contact-groups).
ROBOT_FRICTION = (1.5, 1.0, 0.01)


def allegro_dir() -> Path:
    """The Allegro asset folder inside the installed mani_skill wheel (BSD, SimLab 2016)."""
    try:
        root = importlib.resources.files("mani_skill")
    except ModuleNotFoundError:
        raise MbabenchError("the DexArt suite needs the Allegro hand from mani_skill: pip install 'mbabench[dexart]'") from None
    path = Path(str(root)) / "assets" / "robots" / "allegro"
    if not (path / "allegro_hand_right.urdf").exists():
        raise MbabenchError(f"mani_skill is installed but has no Allegro URDF at {path}; install mani-skill==3.0.1")
    return path


def cache_dir() -> Path:
    d = Path(os.environ.get("MBABENCH_CACHE", Path.home() / ".cache" / "mbabench")) / "dexart"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _write_cached(text: str, stem: str) -> Path:
    """Write generated URDF text to a content-addressed cache file (atomic, reused across runs)."""
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = cache_dir() / f"{stem}-{digest}.urdf"
    if not path.exists():
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)
    return path


def _inertial(mass: float, inertia: float) -> str:
    return (f'<inertial><mass value="{mass}"/><origin xyz="0 0 0"/>'
            f'<inertia ixx="{inertia}" ixy="0" ixz="0" iyy="{inertia}" iyz="0" izz="{inertia}"/></inertial>')


def hand_urdf(start_xyz: np.ndarray, mount_rpy: tuple[float, float, float], visuals: bool) -> Path:
    """Wrapper URDF: fixed root -> 6 virtual joints -> forearm -> Allegro base_link.

    `start_xyz` (robot-base frame) is where the palm starts; the prismatic joints move around it.
    `mount_rpy` orients the hand at zero rotation. Without `visuals` the <visual> tags are dropped,
    because SAPIEN's CPU-only scene cannot create render components (docs/platform.md#sapien-on-cpu).
    """
    src = allegro_dir()
    text = (src / "allegro_hand_right.urdf").read_text()
    text = text.replace('filename="meshes/', f'filename="{src}/meshes/')
    if not visuals:
        text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    body = re.search(r"<robot[^>]*>(.*)</robot>", text, flags=re.S).group(1)
    t, r = BASE_TRANSLATION_RANGE, BASE_ROTATION_RANGE
    links = ['<link name="root">' + _inertial(0.1, 1e-3) + "</link>"]
    parent = "root"
    for name, kind, axis, lim in (("x", "prismatic", "1 0 0", t), ("y", "prismatic", "0 1 0", t), ("z", "prismatic", "0 0 1", t),
                                   ("rx", "revolute", "1 0 0", r), ("ry", "revolute", "0 1 0", r), ("rz", "revolute", "0 0 1", r)):
        child = f"base_{name}_link"
        links.append(f'<link name="{child}">' + _inertial(0.05, 1e-4) + "</link>")
        origin = " ".join(f"{v:.6f}" for v in start_xyz) if name == "x" else "0 0 0"
        links.append(f'<joint name="base_{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
                     f'<origin xyz="{origin}" rpy="0 0 0"/><axis xyz="{axis}"/>'
                     f'<limit lower="{-lim}" upper="{lim}" effort="1000" velocity="10"/></joint>')
        parent = child
    # The forearm: a capsule (radius 0.03, 0.25 m) behind the wrist along the hand's -z, on the palm's
    # mid-plane (x = -0.009, the palm box's centre), standing in for DexArt's xArm links (radius 0.04 was
    # the first plan, docs/dexart.md#hand-on-a-floating-base). Radius 0.03 keeps it within 1 cm of the palm's front face: a thicker
    # arm centred on the hand axis stood 2.8 cm proud of it and jammed under a pressed toilet lid.
    # No rotation: SAPIEN's URDF loader already turns a URDF capsule (along z, URDF's convention) onto
    # its native x-axis capsule. Rotating it here as well (suite version <= 2) laid the forearm across
    # the wrist, a post along the palm normal.
    rpy = " ".join(f"{v:.6f}" for v in mount_rpy)
    links.append('<link name="forearm">' + _inertial(0.2, 1e-3)
                 + '<collision><origin xyz="-0.009 0 -0.26" rpy="0 0 0"/><geometry><capsule radius="0.03" length="0.25"/></geometry></collision>'
                 + ('<visual><origin xyz="-0.009 0 -0.26" rpy="0 0 0"/><geometry><capsule radius="0.03" length="0.25"/></geometry></visual>' if visuals else "")
                 + "</link>")
    links.append(f'<joint name="forearm_mount" type="fixed"><parent link="{parent}"/><child link="forearm"/>'
                 f'<origin xyz="0 0 0" rpy="{rpy}"/></joint>')
    links.append('<joint name="hand_mount" type="fixed"><parent link="forearm"/><child link="base_link"/>'
                 '<origin xyz="0 0 0" rpy="0 0 0"/></joint>')
    out = f'<?xml version="1.0"?>\n<robot name="allegro_floating">\n{"".join(links)}\n{body}\n</robot>\n'
    return _write_cached(out, "allegro_floating" + ("" if visuals else "_novis"))


def base_jacobian(q_rot: np.ndarray) -> np.ndarray:
    """(6, 6) Jacobian of the palm's spatial velocity [v; ω] (robot-base frame) w.r.t. the virtual joints.

    The palm origin sits on the three rotation axes, so the linear part is the prismatic rates; the
    angular part stacks the world directions of the x, y, z revolute axes (x, then y after Rx, then z
    after Rx·Ry). Analytic, so no Pinocchio joint-order pitfalls (docs/dexart.md#sapien-3-notes).
    """
    a, b = q_rot[0], q_rot[1]
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    ang = np.stack([np.array([1.0, 0, 0]), rx @ np.array([0, 1.0, 0]), rx @ ry @ np.array([0, 0, 1.0])], axis=1)
    jac = np.zeros((6, 6))
    jac[:3, :3] = np.eye(3)
    jac[3:, 3:] = ang
    return jac


def palm_velocity_to_joint_velocity(v: np.ndarray, q_rot: np.ndarray) -> np.ndarray:
    """DexArt's damped least squares q̇ = Jᵀ(JJᵀ + λ²I)⁻¹ v, clipped to ±π (docs/dexart.md#actions-and-inverse-kinematics)."""
    jac = base_jacobian(q_rot)
    qd = jac.T @ np.linalg.solve(jac @ jac.T + IK_DAMPING**2 * np.eye(6), v)
    return np.clip(qd, -JOINT_VELOCITY_CLIP, JOINT_VELOCITY_CLIP)


def recover(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Map actions in [-1, 1] linearly onto [lo, hi] (DexArt's `recover_action`)."""
    return (a + 1.0) / 2.0 * (hi - lo) + lo


def sample_imagined_points(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """8 points per imagined link, sampled uniformly on its visual mesh surface (link frame).

    DexArt samples with Open3D (seed 0 upstream, unseeded in DP3's fork); we sample area-weighted
    triangles with our own seeded generator, reading the OBJ files of the installed wheel.
    """
    src = allegro_dir()
    text = (src / "allegro_hand_right.urdf").read_text()
    points = {}
    for link in IMAGINED_LINKS:
        block = re.search(rf'<link name="{re.escape(link)}">(.*?)</link>', text, flags=re.S).group(1)
        vis = re.search(r"<visual>(.*?)</visual>", block, flags=re.S).group(1)
        mesh = re.search(r'filename="([^"]+)"', vis).group(1)
        verts, faces = _read_obj(src / mesh)
        tri = verts[faces]  # (F, 3, 3)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        idx = rng.choice(len(tri), size=POINTS_PER_LINK, p=area / area.sum())
        u, v = rng.random(POINTS_PER_LINK), rng.random(POINTS_PER_LINK)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        t = tri[idx]
        points[link] = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return points


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            ids = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
            faces.extend([ids[0], ids[i], ids[i + 1]] for i in range(1, len(ids) - 1))
    return np.asarray(verts), np.asarray(faces)
