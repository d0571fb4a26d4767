"""Articulated objects of the four DexArt tasks, written by mbabench as URDF text with primitives.

DexArt's PartNet-Mobility instances come from a download that is not public (docs/dexart.md#assets).
Each task here has a generator that turns a seeded draw of sizes (the ranges of docs/dexart.md#procedural-objects)
into one URDF; instance k of a split always has the same parameters, and the seen and unseen splits
use different seeds with DexArt's split sizes (laptop 11/6, faucet 11/7, toilet 17/11, bucket 11/8).

Every moving link has its frame origin on its joint axis, as in PartNet-Mobility URDFs, so DexArt's
"link origin" handle points keep their meaning. `left` is the closed / folded joint value and
`middle` the target; progress runs from 0 at the start pose to 1 at `middle` (docs/dexart.md#the-four-tasks).

`MBABENCH_DEXART_ASSETS=/path/to/dexart/assets` switches the instances to the original
PartNet-Mobility objects (see `original_instances`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from mbabench.errors import MbabenchError

TASKS = ("laptop", "faucet", "toilet", "bucket")
SPLIT_SIZES = {"laptop": (11, 6), "faucet": (11, 7), "toilet": (17, 11), "bucket": (11, 8)}
_SPLIT_SEED = {"seen": 0, "unseen": 1}
# PartNet-Mobility ids of DexArt's instances (docs/dexart.md#object-instances), used with MBABENCH_DEXART_ASSETS.
PARTNET_IDS = {
    "laptop": ([11395, 11405, 11406, 11477, 11581, 11586, 9996, 10090, 10098, 10101, 10125],
               [9748, 9912, 9918, 9960, 9968, 9992]),
    "faucet": ([148, 693, 822, 857, 991, 1011, 1053, 1288, 1343, 1370, 1466],
               [1556, 1633, 1646, 1667, 1741, 1832, 1925]),
    "toilet": ([102677, 102687, 102689, 102692, 102697, 102699, 102701, 102703, 102707, 102708, 103234, 102663,
                102666, 102667, 102669, 102670, 102675],
               [101320, 102621, 102622, 102630, 102634, 102645, 102648, 102651, 102652, 102654, 102658]),
    "bucket": ([100431, 100435, 100438, 100439, 100441, 100444, 100446, 100448, 100454, 100461, 100462],
               [100468, 100470, 100473, 100482, 100484, 100486, 102352, 102358]),
}
ASSETS_ENV = "MBABENCH_DEXART_ASSETS"


@dataclasses.dataclass(frozen=True)
class ObjectInstance:
    """One articulated object: its URDF and the per-instance facts DexArt keeps in annotation files."""

    task: str
    name: str  # "laptop-seen-03" or the PartNet id
    urdf: str  # URDF text (procedural) ...
    urdf_path: str | None  # ... or a file (original assets)
    joint: str  # the moving joint
    moving_link: str  # the link MBA's object pose follows for laptop / faucet / toilet
    body_link: str  # the root body (the bucket's lifted link)
    left: float  # start-side joint value (closed lid, folded handle)
    middle: float  # target joint value
    handle_point: tuple[float, float, float]  # in the moving link's frame (docs/dexart.md#contacts-states-and-rewards)
    offset: tuple[float, float, float]  # object root position relative to the robot base
    densities: dict  # link name -> density (kg/m^3)
    joint_friction: float
    scale: float = 1.0


def _fmt(values) -> str:
    return " ".join(f"{float(v):.5f}" for v in values)


def _box(xyz, size, rgb, rpy=(0.0, 0.0, 0.0)) -> str:
    """A box collision shape plus the same box as a coloured visual (stripped for CPU-only scenes)."""
    geom = f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/><geometry><box size="{_fmt(size)}"/></geometry>'
    colour = f'<material name="c{_fmt(rgb).replace(" ", "_")}"><color rgba="{_fmt(rgb)} 1"/></material>'
    return f"<collision>{geom}</collision><visual>{geom}{colour}</visual>"


def _joint(name: str, parent: str, child: str, xyz, axis, lo: float, hi: float) -> str:
    return (f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{" ".join(f"{v:.5f}" for v in xyz)}" rpy="0 0 0"/><axis xyz="{axis}"/>'
            f'<limit lower="{lo:.5f}" upper="{hi:.5f}" effort="100" velocity="10"/></joint>')


def _robot(name: str, parts: list[str]) -> str:
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n' + "\n".join(parts) + "\n</robot>\n"


# ----------------------------------------------------------------------------- generators
# Each takes a Generator and returns an ObjectInstance. Object frame: z up, the side facing the robot
# is -x (laptop, faucet, bucket at yaw 0) or -y (toilet, which DexArt yaws by -90°).

def _laptop(rng: np.random.Generator, name: str) -> ObjectInstance:
    # docs/dexart.md#procedural-objects: base 0.28-0.36 x 0.20-0.25 x 0.015-0.025 m; lid of the same footprint,
    # 0.005-0.010 m thick; hinge on the far edge (+x), free edge toward the robot.
    depth, width = rng.uniform(0.28, 0.36), rng.uniform(0.20, 0.25)
    h, t = rng.uniform(0.015, 0.025), rng.uniform(0.005, 0.010)
    parts = [
        '<link name="base">' + _box((0, 0, h / 2), (depth, width, h), (0.3, 0.3, 0.35)) + "</link>",
        # Lid frame on the hinge; closed (q = 0) it lies on the base, extending toward -x.
        '<link name="lid">' + _box((-depth / 2, 0, t / 2), (depth, width, t), (0.55, 0.55, 0.6)) + "</link>",
        # Axis +y: a positive angle lifts the free edge (x = -depth) upward.
        _joint("hinge", "base", "lid", (depth / 2, 0, h), "0 1 0", 0.0, 3.0),
    ]
    return ObjectInstance(
        task="laptop", name=name, urdf=_robot(name, parts), urdf_path=None, joint="hinge", moving_link="lid",
        body_link="base", left=0.0, middle=np.pi / 2, handle_point=(-depth, 0.0, t), offset=(0.5, 0.0, 0.0),
        densities={"base": 500.0, "lid": 500.0}, joint_friction=5.0)


# Deviation: DexArt sets joint friction 5 on every faucet joint (docs/dexart.md#the-four-tasks). In SAPIEN 3
# (PhysX 5) that coefficient scales with the joint's reaction force, so a finger pushing our short
# (0.06-0.12 m), heavy (density 7800, ~0.7 kg) lever presses the joint harder than it turns it: the
# lever locked (10 N·m applied for 1 s turned it 3e-4 rad; the scripted expert and PPO never moved
# it). At 0.1, 0.5 N·m turns it ~0.27 rad in 1 s and it stays where it is left.
FAUCET_JOINT_FRICTION = 0.1


def _faucet(rng: np.random.Generator, name: str) -> ObjectInstance:
    # docs/dexart.md#procedural-objects: base disc r 0.03-0.05, column 0.10-0.25 m, spout 0.10-0.20 m; lever
    # 0.06-0.12 m long, 0.015-0.025 m thick, on top of the column, vertical axis, |q| > 1.5 reachable.
    r, height, spout = rng.uniform(0.03, 0.05), rng.uniform(0.10, 0.25), rng.uniform(0.10, 0.20)
    lever, thick = rng.uniform(0.06, 0.12), rng.uniform(0.015, 0.025)
    col = 0.7 * r
    body = [
        _box((0, 0, 0.01), (2 * r, 2 * r, 0.02), (0.7, 0.7, 0.75)),
        _box((0, 0, height / 2), (2 * col, 2 * col, height), (0.7, 0.7, 0.75)),
        # The spout leaves the column below the lever, pointing away from the robot (+x).
        _box((spout / 2, 0, height - 0.03), (spout, 0.025, 0.02), (0.7, 0.7, 0.75)),
    ]
    parts = [
        '<link name="body">' + "".join(body) + "</link>",
        # Lever frame on the vertical axis at the column top; the lever points at the robot (-x).
        '<link name="handle">' + _box((-lever / 2, 0, thick / 2), (lever, thick, thick), (0.8, 0.2, 0.2))
        + _box((0, 0, thick / 2), (2 * col, 2 * col, thick), (0.8, 0.2, 0.2)) + "</link>",
        _joint("switch", "body", "handle", (0, 0, height), "0 0 1", -1.9, 1.9),
    ]
    return ObjectInstance(
        task="faucet", name=name, urdf=_robot(name, parts), urdf_path=None, joint="switch", moving_link="handle",
        body_link="body", left=0.0, middle=0.0, handle_point=(0.0, 0.0, 0.0), offset=(0.5, 0.0, 0.0),
        densities={"body": 7800.0, "handle": 7800.0}, joint_friction=FAUCET_JOINT_FRICTION)


def _toilet(rng: np.random.Generator, name: str) -> ObjectInstance:
    # docs/dexart.md#procedural-objects: bowl 0.35-0.45 wide, 0.45-0.60 deep, 0.35-0.45 high, tank behind; lid
    # 0.01-0.03 m thick; lateral hinge at the back of the bowl; front along local -y.
    width, depth, height = rng.uniform(0.35, 0.45), rng.uniform(0.45, 0.60), rng.uniform(0.35, 0.45)
    thick, tank = rng.uniform(0.01, 0.03), rng.uniform(0.15, 0.20)
    bowl_depth = depth - tank
    body = [
        _box((0, -tank / 2, height / 2), (width, bowl_depth, height), (0.92, 0.92, 0.9)),
        _box((0, bowl_depth / 2, height / 2 + 0.15), (width, tank, height + 0.3), (0.92, 0.92, 0.9)),
    ]
    lid_len = bowl_depth - 0.01
    parts = [
        '<link name="body">' + "".join(body) + "</link>",
        '<link name="lid">' + _box((0, -lid_len / 2, thick / 2), (0.95 * width, lid_len, thick), (0.6, 0.7, 0.9)) + "</link>",
        # Axis -x: a positive angle lifts the front edge (y = -lid_len) upward.
        _joint("lid_hinge", "body", "lid", (0, bowl_depth / 2 - tank / 2 - 0.005, height), "-1 0 0", 0.0, 1.9),
    ]
    return ObjectInstance(
        task="toilet", name=name, urdf=_robot(name, parts), urdf_path=None, joint="lid_hinge", moving_link="lid",
        body_link="body", left=0.0, middle=np.pi / 2, handle_point=(0.0, -lid_len, thick), offset=(0.65, 0.0, -0.4),
        densities={"body": 50.0, "lid": 50.0}, joint_friction=5.0)


# A folded handle lies in the rim's plane, concentric with the wall. Suite version <= 2 had 0.016 m
# from the handle's centre line to the wall, which left 6 mm beside a 1 cm bar: no finger fits
# between them to hook the folded handle. 0.036 m leaves room for a finger (docs/dexart.md#procedural-objects
# says "radius ≈ bucket radius"; real bucket handles pivot on lugs outside the rim).
HANDLE_CLEARANCE = 0.036


def _bucket(rng: np.random.Generator, name: str) -> ObjectInstance:
    # docs/dexart.md#procedural-objects: open cylinder r 0.10-0.15, h 0.15-0.25 from a bottom disc and 12-16 wall
    # boxes; a semicircular handle of the bucket's radius from 10 segments, revolute about the axis
    # through two lugs, [-pi/2, pi/2]; total mass ~0.5-1 kg.
    r, height = rng.uniform(0.10, 0.15), rng.uniform(0.15, 0.25)
    n_wall, wall = int(rng.integers(12, 17)), 0.008
    seg_r = rng.uniform(0.008, 0.012)
    colour = (0.3, 0.5, 0.8)
    body = [_box((0, 0, 0.005), (1.6 * r, 1.6 * r, 0.01), colour)]
    chord = 2 * r * np.tan(np.pi / n_wall) + 0.004
    for k in range(n_wall):
        phi = 2 * np.pi * k / n_wall
        body.append(_box((r * np.cos(phi), r * np.sin(phi), height / 2), (wall, chord, height), colour, rpy=(0, 0, phi)))
    # The handle's arc clears the wall by HANDLE_CLEARANCE (centre line to wall); the pivot lugs on the
    # +-y sides reach out to it.
    arc_r = r + wall / 2 + HANDLE_CLEARANCE
    for s in (-1, 1):
        body.append(_box((0, s * (r + arc_r) / 2, height - 0.01), (arc_r - r + 0.01, 0.02, 0.02), colour))
    # Handle frame on the lug axis (y); upright (q = 0) it is an arc over the top in the y-z plane.
    n_seg = 10
    handle = []
    for k in range(n_seg):
        a0, a1 = np.pi * k / n_seg, np.pi * (k + 1) / n_seg
        mid = 0.5 * (a0 + a1)
        length = 2 * arc_r * np.sin(np.pi / n_seg / 2) + seg_r
        # Segment centre on the arc; the box's long (z) axis along the tangent (0, -sin, cos) = Rx(mid)·z.
        handle.append(_box((0, arc_r * np.cos(mid), arc_r * np.sin(mid)), (2 * seg_r, 2 * seg_r, length),
                           (0.2, 0.2, 0.2), rpy=(mid, 0, 0)))
    parts = [
        '<link name="body">' + "".join(body) + "</link>",
        '<link name="handle">' + "".join(handle) + "</link>",
        _joint("handle", "body", "handle", (0, 0, height), "0 1 0", -np.pi / 2, np.pi / 2),
    ]
    # Shell volume ≈ bottom + walls; pick the density that makes the body weigh ~0.7 kg and the
    # handle ~0.1 kg (DexArt's 7800 applied to PartNet convex pieces of unknown volume; a solid steel
    # shell of these sizes would be several kg, beyond the 10 N finger drives, docs/dexart.md#procedural-objects).
    body_volume = (1.6 * r) ** 2 * 0.01 + n_wall * wall * chord * height + 2 * (arc_r - r + 0.01) * 0.02**2
    handle_volume = n_seg * (2 * seg_r) ** 2 * (np.pi * arc_r / n_seg + seg_r)
    # left: folded down toward +x in the bucket frame, i.e. toward the robot once DexArt's 180° yaw
    # is applied; 0.2 rad short of the limit, as DexArt's laptop starts 0.2 rad off the closed pose.
    return ObjectInstance(
        task="bucket", name=name, urdf=_robot(name, parts), urdf_path=None, joint="handle", moving_link="handle",
        body_link="body", left=np.pi / 2 - 0.2, middle=0.0, handle_point=(0.0, 0.0, arc_r), offset=(0.5, 0.0, -0.3),
        densities={"body": 0.7 / body_volume, "handle": 0.1 / handle_volume}, joint_friction=0.0)


_GENERATORS = {"laptop": _laptop, "faucet": _faucet, "toilet": _toilet, "bucket": _bucket}


def procedural_instances(task: str, split: str = "seen") -> list[ObjectInstance]:
    """The generated instances of a task's split; instance k is the same on every machine."""
    if task not in _GENERATORS:
        raise MbabenchError(f"unknown DexArt task {task!r}; expected one of {', '.join(TASKS)}")
    if split not in _SPLIT_SEED:
        raise MbabenchError(f"unknown instance split {split!r}; expected seen or unseen")
    n = SPLIT_SIZES[task][0 if split == "seen" else 1]
    out = []
    for k in range(n):
        rng = np.random.default_rng([TASKS.index(task), _SPLIT_SEED[split], k])
        out.append(_GENERATORS[task](rng, f"{task}-{split}-{k:02d}"))
    return out


def instances(task: str, split: str = "seen") -> list[ObjectInstance]:
    """The instance list a task's env cycles through: the original assets when configured, else ours."""
    root = os.environ.get(ASSETS_ENV)
    return original_instances(task, split, Path(root)) if root else procedural_instances(task, split)


# ----------------------------------------------------------------------------- original assets
# DexArt's asset folder (docs/dexart.md#rebuilding-without-the-assets): sapien/<id>/mobility.urdf (bucket:
# sapien/<id>_thick_handle/), annotation/<task>_joint_annotation.json with per-instance `left` and
# `middle` (bucket may add `min`/`max`), <task>_scale.json, <task>_<robot>_relative_position.json and
# toilet_joint.txt. The exact structure of those files is not public ([open] in docs/dexart.md#assets); we
# read them as {"<id>": {...}} / {"<id>": scale} / {"<id>": [x, y, z]} and toilet_joint.txt as
# whitespace-separated lines "<id> <lid joint> <lid link> <body link> [seat link]". If a file differs,
# the error names it.
_ORIGINAL = {  # joint, moving link, body link, density, friction  (docs/dexart.md#the-four-tasks)
    "laptop": (None, None, None, 500.0, 5.0),  # DexArt uses qpos[0] and the child of the hinge
    "faucet": ("switch", None, None, 7800.0, 5.0),
    "toilet": (None, None, None, 50.0, 5.0),
    "bucket": ("handle", "link_0", "link_1", {"link_0": 100.0, "link_1": 7800.0}, 0.0),  # handle 100, body 7800
}


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise MbabenchError(f"{ASSETS_ENV}: {path} is missing") from None
    except json.JSONDecodeError as e:
        raise MbabenchError(f"{ASSETS_ENV}: {path} is not valid JSON ({e.msg})") from None


def original_instances(task: str, split: str, root: Path) -> list[ObjectInstance]:
    """DexArt's PartNet-Mobility instances from a local copy of its `assets/` folder."""
    if not root.is_dir():
        raise MbabenchError(f"{ASSETS_ENV}={root} is not a folder")
    ids = PARTNET_IDS[task][0 if split == "seen" else 1]
    ann = _read_json(root / "annotation" / f"{task}_joint_annotation.json")
    scale_path = root / "annotation" / f"{task}_scale.json"
    scales = _read_json(scale_path) if scale_path.exists() else {}
    pos_path = root / "annotation" / f"{task}_allegro_hand_xarm6_wrist_mounted_face_front_relative_position.json"
    if not pos_path.exists() and task != "laptop":  # DexArt's laptop alone falls back to (0, 0, 0.1)
        raise MbabenchError(f"{ASSETS_ENV}: {pos_path} is missing")
    positions = _read_json(pos_path) if pos_path.exists() else {}
    toilet = {}
    if task == "toilet":
        path = root / "annotation" / "toilet_joint.txt"
        if not path.exists():
            raise MbabenchError(f"{ASSETS_ENV}: {path} is missing")
        for line in path.read_text().split("\n"):
            tok = line.split()
            if len(tok) >= 4:
                toilet[tok[0]] = tok[1:]
    joint, moving, body, density, friction = _ORIGINAL[task]
    out = []
    for pid in ids:
        key = str(pid)
        folder = root / "sapien" / (f"{pid}_thick_handle" if task == "bucket" else key)
        urdf = folder / "mobility.urdf"
        if not urdf.exists():
            raise MbabenchError(f"{ASSETS_ENV}: {urdf} is missing")
        if key not in ann or "left" not in ann[key] or "middle" not in ann[key]:
            raise MbabenchError(f"{ASSETS_ENV}: {task}_joint_annotation.json has no left/middle for {pid}")
        j, m, b = joint, moving, body
        if task == "toilet":
            if key not in toilet:
                raise MbabenchError(f"{ASSETS_ENV}: toilet_joint.txt has no line for {pid}")
            j, m, b = toilet[key][0], toilet[key][1], toilet[key][2]
        off = positions.get(key, (0.5, 0.0, 0.1))
        out.append(ObjectInstance(
            task=task, name=key, urdf="", urdf_path=str(urdf), joint=j or "", moving_link=m or "", body_link=b or "",
            left=float(ann[key]["left"]), middle=float(ann[key]["middle"]), handle_point=(np.nan, np.nan, np.nan),
            offset=tuple(float(v) for v in off), densities=density if isinstance(density, dict) else {"*": density},
            joint_friction=friction,
            scale=float(scales.get(key, 1.0))))
    return out
