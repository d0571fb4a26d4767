"""A privileged scripted expert for the four procedural DexArt tasks.

Why it exists: DexArt's demos come from PPO checkpoints that are not public (docs/dexart.md#ppo-expert), and a
PPO expert retrained on our rebuild did not succeed within the budget a CPU machine allows. A
hand-written controller on the privileged `full_state` proves that each task is solvable with the
env's thresholds and reward untouched, and it records demos when no PPO checkpoint exists. It is a
**deviation** from DexArt/DP3, whose demos are PPO rollouts: scripted demos are smoother and more
uniform than RL ones.

It acts on `obs["full_state"]` only (no rendering needed, so demo generation can probe episodes
without cameras) and uses what that state carries: the palm pose (virtual-joint values), the moving
link's pose (the bucket: the body's), the joint value and the handle point. It also uses how our
generators build each object (`mbabench.suites.dexart.objects`): the moving link's frame sits on
the joint axis with a known axis direction. With DexArt's original assets (MBABENCH_DEXART_ASSETS)
that knowledge does not hold, so the expert refuses them.

Each episode is a short sequence of phases, each a palm pose target in the moving link's frame and
a finger posture; the palm is driven there with a proportional law on the 6-d palm velocity action:
* laptop, toilet: palm up, the hand slides under the lid near its free edge with its fingers along
  the hinge axis (so the forearm stays horizontal beside the lid as the hand turns, and the spread
  thumb stays off the lid), palm and slightly curled fingers pressed on the lid's underside; then the
  hand turns with the lid about the hinge, a little ahead of it, slowing down near upright.
* faucet: the palm presses on the lever from above with the fingers curled over its far side; then
  the hand turns about the faucet's vertical axis, pushing the lever with the fingers, and squeezes
  (all fingers curled) once the lever has turned far enough, so that palm and fingers touch it.
* bucket: the hand, pitched fingers-down so that its forearm clears the robot's pedestal, slides its
  fingertips under the folded handle (which lies toward the robot) and pushes it round over the top;
  the handle falls onto the far side. The hand then comes down on it from above, palm on the bar,
  hooks its fingers round and under it, raises it part of the way round, and lifts straight up: the
  bucket swings under the bar, which brings the handle upright relative to the bucket.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec

# Standard Allegro right-hand limits in the env's finger order (joint_0,4,8,12, 1,5,9,13, 2,6,10,14,
# 3,7,11,15; mbabench.suites.dexart.robot.FINGER_JOINTS), docs/dexart.md#allegro-joint-limits.
_LIMITS = {0: (-0.47, 0.47), 1: (-0.196, 1.61), 2: (-0.174, 1.709), 3: (-0.227, 1.618),
           12: (0.263, 1.396), 13: (-0.105, 1.163), 14: (-0.189, 1.644), 15: (-0.162, 1.719)}
_ORDER = (0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15)
_KIND = {0: 0, 4: 0, 8: 0, 1: 1, 5: 1, 9: 1, 2: 2, 6: 2, 10: 2, 3: 3, 7: 3, 11: 3, 12: 12, 13: 13, 14: 14, 15: 15}
FINGER_LO = np.array([_LIMITS[_KIND[j]][0] for j in _ORDER])
FINGER_HI = np.array([_LIMITS[_KIND[j]][1] for j in _ORDER])
# The hand's rest orientation on the floating base (robot.hand_urdf mount rpy (0, pi/2, 0)).
MOUNT = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])

LIN_GAIN, ANG_GAIN = 10.0, 6.0  # palm velocity per unit pose error (1/s); actions saturate at ±1


def _posture(index, middle, ring, thumb: tuple[float, float, float, float]) -> np.ndarray:
    """Finger joint angles (rad): per finger one flexion angle for its three flexion joints, or a
    (joint 1, joint 2, joint 3) triple."""
    q = np.zeros(16)
    for k, f in enumerate((index, middle, ring)):  # abduction 0, flexion on joints 1-3 of the finger
        q[[4 + k, 8 + k, 12 + k]] = f
    q[3], q[7], q[11], q[15] = thumb
    return np.clip(q, FINGER_LO, FINGER_HI)


OPEN = FINGER_LO.copy()  # every joint at its lower limit: fingers bent slightly back, thumb spread
CURL = _posture(1.3, 1.3, 1.3, (1.2, 0.6, 0.6, 0.6))
PRESS = _posture(0.5, 0.5, 0.5, (0.263, 0.0, 0.0, 0.0))  # slight flexion: fingertips press what the palm touches
SQUEEZE = _posture(0.9, 0.9, 0.9, (0.263, 0.0, 0.0, 0.0))
HOOK = _posture(1.5, 1.5, 1.5, (0.3, 0.0, 0.0, 0.0))
BUCKET_FLEX = (1.1, 1.7, 1.6)  # bucket: joints 1-3 of each finger wrap the handle's bar
BUCKET_HOOK = _posture(BUCKET_FLEX, BUCKET_FLEX, BUCKET_FLEX, (0.263, 0.0, 0.0, 0.0))


def finger_action(q: np.ndarray) -> np.ndarray:
    """Absolute finger targets (rad) -> a[6:22] (the env maps [-1, 1] linearly onto the limits)."""
    return np.clip(2.0 * (q - FINGER_LO) / (FINGER_HI - FINGER_LO) - 1.0, -1.0, 1.0)


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _quat_to_mat(q) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _axis_angle(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _rotvec(mat) -> np.ndarray:
    """Rotation vector of a rotation matrix (axis · angle)."""
    cos = np.clip((np.trace(mat) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-6:
        return np.zeros(3)
    v = np.array([mat[2, 1] - mat[1, 2], mat[0, 2] - mat[2, 0], mat[1, 0] - mat[0, 1]])
    if np.pi - angle < 1e-3:  # near pi the antisymmetric part vanishes; use the diagonal
        axis = np.sqrt(np.clip((np.diag(mat) + 1) / 2, 0, None))
        i = int(np.argmax(axis))
        axis[np.arange(3) != i] *= np.sign(mat[i, np.arange(3) != i] + mat[np.arange(3) != i, i])
        return axis / np.linalg.norm(axis) * angle
    return v / (2 * np.sin(angle)) * angle


def hand_frame(fingers, palm_normal) -> np.ndarray:
    """Rotation whose hand z axis points along `fingers` and hand x axis (the palm's front: fingers
    curl toward it) along `palm_normal` (orthogonalised)."""
    z = np.asarray(fingers, dtype=np.float64)
    z = z / np.linalg.norm(z)
    x = np.asarray(palm_normal, dtype=np.float64)
    x = x - x.dot(z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


@dataclasses.dataclass
class State:
    """The parts of DexArt's `full_state` (env._full_state) the controller reads, robot-base frame."""

    palm: np.ndarray  # palm position
    palm_rot: np.ndarray  # palm (base_link) rotation
    link_pos: np.ndarray  # moving link (bucket: body) position ...
    link_rot: np.ndarray  # ... and rotation
    q: float  # moving joint value
    handle: np.ndarray  # the task's handle point
    progress: float
    lift: float
    tips: np.ndarray  # (4, 3) fingertips: thumb, index, middle, ring

    @classmethod
    def parse(cls, full: np.ndarray, agent_pos_dim: int, robot_base: np.ndarray) -> "State":
        from mbabench.suites.dexart.observations import full_state_slices

        part = {name: full[where].astype(np.float64) for name, where in full_state_slices(agent_pos_dim).items()}
        qpos = full[:22].astype(np.float64)
        return cls(palm=full[28:31].astype(np.float64) - robot_base,
                   palm_rot=_rx(qpos[3]) @ _ry(qpos[4]) @ _rz(qpos[5]) @ MOUNT,
                   link_pos=part["object_pose"][:3], link_rot=_quat_to_mat(part["object_pose"][3:]),
                   q=float(part["joint"][0]), handle=part["handle"],
                   progress=float(part["progress"][0]), lift=float(part["lift"][0]),
                   # the env stores fingertips relative to the handle point
                   tips=part["tips_to_handle"].reshape(4, 3) + part["handle"])


# Lid tasks, in the lid link's frame (objects._laptop, objects._toilet): the hinge axis (a positive
# angle opens), the direction from the hinge to the free edge, and the lid's outer normal when closed.
LIDS = {"laptop": (np.array([0.0, 1.0, 0.0]), np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])),
        "toilet": (np.array([-1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]))}


class DexArtScriptedExpert:
    """Phase machine; `act(obs)` returns the 22-d action. Deterministic given the observations."""

    needs_render = False  # acts on full_state only

    # Tuning, in metres / radians (chosen by hand on the seen instances, then frozen).
    LID_INSET = 0.06  # palm centre this far in from the lid's free edge
    LID_PRESS = 0.006  # back of the hand this far into the lid's underside (pressing keeps contact)
    PALM_FRONT = 0.0117  # base_link's front face lies 0.0117 m along the hand's +x (Allegro URDF)
    LEAD = 0.15  # the hand turns this far ahead of the joint (rad), so it keeps pushing

    def __init__(self, spec: TaskSpec):
        self.spec = spec
        self.task = spec.name
        from mbabench.suites.dexart.scene import TASKS

        self.base = np.asarray(TASKS[self.task].robot_base)  # the env's, so the two cannot drift apart
        self.reset()

    def reset(self) -> None:
        self.phase = 0
        self.phase_steps = 0
        self.sign = None  # faucet: which way the lever turns (fixed at the first step)
        self.bucket_geometry = None  # bucket: (handle radius, pivot height), read at the first step
        self.lift_from = None  # bucket: palm position where the straight lift starts

    # ------------------------------------------------------------------ control
    def _servo(self, s: State, pos, rot, fingers, max_lin=1.0) -> np.ndarray:
        a = np.zeros(22)
        v = LIN_GAIN * (np.asarray(pos) - s.palm)
        n = np.linalg.norm(v)
        if n > max_lin:
            v *= max_lin / n
        a[:3] = v
        a[3:6] = np.clip(ANG_GAIN * _rotvec(rot @ s.palm_rot.T), -1.0, 1.0)
        a[6:] = finger_action(fingers)
        return a

    @staticmethod
    def _err(s: State, pos, rot) -> tuple[float, float]:
        return float(np.linalg.norm(np.asarray(pos) - s.palm)), float(np.linalg.norm(_rotvec(rot @ s.palm_rot.T)))

    def _next(self):
        self.phase += 1
        self.phase_steps = 0

    def act(self, obs: dict) -> np.ndarray:
        if C.FULL_STATE not in obs:
            raise MbabenchError(f"{self.spec.id}: the scripted expert needs obs[{C.FULL_STATE!r}]")
        s = State.parse(np.asarray(obs[C.FULL_STATE]), self.spec.agent_pos_dim, self.base)
        action = getattr(self, "_" + ("lid" if self.task in LIDS else self.task))(s)
        self.phase_steps += 1
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    # ------------------------------------------------------------------ laptop, toilet
    def _lid(self, s: State) -> np.ndarray:
        axis, out, normal = LIDS[self.task]
        R = s.link_rot
        local_handle = R.T @ (s.handle - s.link_pos)
        length = float(local_handle @ out)  # hinge to free edge
        # Fingers along the hinge axis (so the forearm stays horizontal beside the lid as the hand
        # turns), pointing the way that puts the thumb (hand +y, spread at its lower limits and
        # standing out past the palm) beyond the free edge, off the lid.
        fingers = np.sign(np.cross(axis, normal) @ out) * axis
        # Palm 5 cm off the lid's centre line toward the forearm: the fingertips then end inside the
        # lid (it is 0.20-0.25 m wide) and the forearm clears its side.
        palm_local = out * (length - self.LID_INSET) - normal * (self.PALM_FRONT - self.LID_PRESS) - fingers * 0.05
        rot_local = hand_frame(fingers, normal)  # the palm's front (+x) against the underside

        def world(q_ahead: float, offset=np.zeros(3)):
            turn = _axis_angle(axis, q_ahead)
            return s.link_pos + R @ (turn @ (palm_local + offset)), R @ turn @ rot_local

        if self.phase == 0:  # turn the hand on the way to a point well in front of and above the free edge
            pos, rot = world(0.0, out * 0.25)
            pos = pos + np.array([0.0, 0.0, 0.08])
            if self._err(s, pos, rot)[1] < 0.15 or self.phase_steps > 90:
                self._next()
            return self._servo(s, pos, rot, OPEN, max_lin=0.4)
        if self.phase == 1:  # in front of the free edge, a little below the lid's plane
            pos, rot = world(0.0, out * 0.15 - normal * 0.015)
            if self._err(s, pos, rot)[0] < 0.015 or self.phase_steps > 40:
                self._next()
            return self._servo(s, pos, rot, OPEN)
        if self.phase == 2:  # slide under the lid, fingers bent back away from it
            pos, rot = world(0.0, -normal * 0.01)
            if self._err(s, pos, rot)[0] < 0.01 or self.phase_steps > 30:
                self._next()
            return self._servo(s, pos, rot, OPEN, max_lin=0.5)
        # Ease off near upright and aim a little short of it (DexArt's progress falls again past
        # `middle`). The joint friction holds the lid wherever the hand leaves it. Past the goal the
        # lead turns negative but stays half the overshoot, so the hand keeps touching the lid
        # (which creeps on slowly) instead of leaving it: palm and fingers must touch for success.
        # (Tried: stopping at the goal pose loses the contact; pressing at the lid runs away.)
        goal = np.pi / 2 - 0.015
        pos, rot = world(float(np.clip(0.5 * (goal - s.q), -0.3, self.LEAD)))
        # In the success band, curl the fingers further so that they press on the lid too.
        fingers = SQUEEZE if s.progress > 0.9 else PRESS
        return self._servo(s, pos, rot, fingers, max_lin=0.3 if s.q < 1.0 else 0.12)

    # ------------------------------------------------------------------ faucet
    FAUCET_GRASP = 0.05  # grasp the lever this far from the pivot (every lever is >= 0.06 m long)
    FAUCET_TOP = 0.025  # the thickest lever's top above its frame (objects._faucet: 0.015-0.025 m)
    FAUCET_PRESS = 0.006

    def _faucet(self, s: State) -> np.ndarray:
        R = s.link_rot
        z, y = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
        if self.sign is None:
            # Fingers across the lever, the forearm toward the robot (world -x); the hand turns the
            # lever the way that pushes it with the curled fingers (lever velocity along -fingers).
            self.sign = 1.0 if (R @ y)[0] >= 0 else -1.0
        fingers = self.sign * y
        lever = np.array([-self.FAUCET_GRASP, 0.0, self.FAUCET_TOP])
        palm_local = lever + fingers * 0.014 + z * (self.PALM_FRONT - self.FAUCET_PRESS)
        rot_local = hand_frame(fingers, -z)  # palm down on the lever

        def world(ahead: float, offset=np.zeros(3)):
            turn = _axis_angle(z, self.sign * ahead)
            return s.link_pos + R @ (turn @ (palm_local + offset)), R @ turn @ rot_local

        if self.phase == 0:  # above the lever, turning the hand on the way
            pos, rot = world(0.0, z * 0.08)
            if self._err(s, pos, rot)[1] < 0.1 and self._err(s, pos, rot)[0] < 0.02 or self.phase_steps > 90:
                self._next()
            return self._servo(s, pos, rot, OPEN)
        if self.phase == 1:  # down onto the lever
            pos, rot = world(0.0)
            if self._err(s, pos, rot)[0] < 0.008 or self.phase_steps > 30:
                self._next()
            return self._servo(s, pos, rot, OPEN, max_lin=0.4)
        if self.phase == 2:  # curl the fingers over the lever's far side
            pos, rot = world(0.0)
            if self.phase_steps > 8:
                self._next()
            return self._servo(s, pos, rot, self._faucet_curl())
        goal = 1.65  # |q| past DexArt's 1.5 rad, short of the 1.9 rad joint limit
        # A bigger lead than the lids': the lever is short, so 0.15 rad would barely close the gap
        # between the curled fingers and the lever.
        if self.phase == 3:
            pos, rot = world(float(np.clip(goal - self.sign * s.q, 0.0, 0.5)))
            if self.sign * s.q > goal - 0.1:
                self._next()
            return self._servo(s, pos, rot, self._faucet_curl(), max_lin=0.3)
        # Turned far enough: squeeze (every finger curled, the palm pressed on) so that the palm and
        # two fingers touch the lever at once, DexArt's "firm contact".
        pos, rot = world(0.0, -z * 0.004)
        return self._servo(s, pos, rot, HOOK, max_lin=0.3)

    def _faucet_curl(self) -> np.ndarray:
        """CURL, except the finger that lands over the pivot (index for sign -1, ring for +1) stays
        open: curled, it jams against the faucet's column and blocks the turn."""
        q = CURL.copy()
        inner = 2 if self.sign > 0 else 0  # finger columns: 0 index, 1 middle, 2 ring
        q[[4 + inner, 8 + inner, 12 + inner]] = FINGER_LO[[4 + inner, 8 + inner, 12 + inner]]
        return q

    # ------------------------------------------------------------------ bucket
    PUSH_PITCH = 0.9  # fingers tipped this far below the horizon (rad) to push: the forearm clears the pedestal
    HOOK_PITCH = 0.35  # ... and this far to hook the handle from above
    BUCKET_LEAD = 0.3  # the hand's target runs this far (rad) ahead of the handle round its pivot
    TIP_BELOW = 0.02  # fingertips this far behind the bar (along its travel) while pushing it
    TIP_OUT = 0.006  # ... and this far outside it when they slide in under it
    BAR_IN_HAND = np.array([0.022, 0.0, -0.005])  # where the hooked bar sits (hand frame: palm front x, fingers z)
    RAISE_UNTIL = -1.2  # raise the hooked handle round its pivot until q passes this, then lift straight up

    def _bucket(self, s: State) -> np.ndarray:
        # objects._bucket: the body frame sits at the bucket's bottom centre; the handle turns about the
        # body's y axis through a pivot at (0, 0, height); at q = +pi/2 it lies folded toward the robot
        # (the body is yawed by pi), at -pi/2 on the far side. The handle point is the top of its arc.
        Rb = s.link_rot
        if self.bucket_geometry is None:  # the handle rests folded at the first step (sin q ~ 1)
            local = Rb.T @ (s.handle - s.link_pos)
            radius = float(local[0] / np.sin(s.q))
            self.bucket_geometry = (radius, float(local[2] - radius * np.cos(s.q)))
        radius, height = self.bucket_geometry
        pivot = s.link_pos + Rb @ np.array([0.0, 0.0, height])

        def bar(q, r=radius):  # the handle point when the handle is at angle q
            return pivot + Rb @ np.array([r * np.sin(q), 0.0, r * np.cos(q)])

        def travel(q):  # the bar's direction of motion as q falls
            return Rb @ np.array([-np.cos(q), 0.0, np.sin(q)])

        fingertips = s.tips[1:].mean(axis=0)  # index, middle, ring

        def tips_to(target, rot, fingers, max_lin=1.0):  # servo the fingertips (the palm keeps its offset)
            return self._servo(s, s.palm + (target - fingertips), rot, fingers, max_lin)

        rot = _ry(self.PUSH_PITCH) @ MOUNT
        if self.phase == 0:  # fingertips outside and below the folded bar, pitching on the way down
            target = bar(np.pi / 2, radius + 0.06) + np.array([0.0, 0.0, -self.TIP_BELOW - 0.02])
            err = self._err(s, s.palm + target - fingertips, rot)
            if err[1] > 0.3:  # keep the height until the forearm has tipped up over the pedestal
                target[2] = max(target[2], fingertips[2])
            if err[0] < 0.02 and err[1] < 0.1 or self.phase_steps > 40:
                self._next()
            return tips_to(target, rot, OPEN)
        if self.phase == 1:  # fingertips in under the bar
            target = bar(np.pi / 2, radius + self.TIP_OUT) + np.array([0.0, 0.0, -self.TIP_BELOW])
            if np.linalg.norm(target - fingertips) < 0.008 or self.phase_steps > 15:
                self._next()
            return tips_to(target, rot, OPEN, max_lin=0.5)
        if self.phase == 2:  # push it round and over the top; it falls onto the far side
            q = min(s.q, np.pi / 2) - self.BUCKET_LEAD
            if s.q < -0.5 or self.phase_steps > 50:
                self._next()
            return tips_to(bar(q) - self.TIP_BELOW * travel(q), rot, OPEN, max_lin=0.6)
        rot = _ry(self.HOOK_PITCH) @ MOUNT
        in_hand = rot @ self.BAR_IN_HAND
        hook = BUCKET_HOOK
        if self.phase == 3:  # above the fallen bar
            target = bar(-np.pi / 2) - in_hand + np.array([0.0, 0.0, 0.08])
            if self._err(s, target, rot)[0] < 0.02 and s.q < -1.4 or self.phase_steps > 30:
                self._next()
            return self._servo(s, target, rot, OPEN)
        if self.phase == 4:  # palm down onto it, fingers reaching past it
            target = bar(-np.pi / 2) - in_hand
            if self._err(s, target, rot)[0] < 0.006 or self.phase_steps > 12:
                self._next()
            return self._servo(s, target, rot, OPEN, max_lin=0.5)
        if self.phase == 5:  # fingers round and under it
            if self.phase_steps > 6:
                self._next()
            return self._servo(s, bar(-np.pi / 2) - in_hand, rot, hook)
        if self.phase == 6:  # raise it part of the way round its pivot
            if s.q > self.RAISE_UNTIL:
                self._next()
                self.lift_from = s.palm.copy()
            return self._servo(s, bar(min(s.q + self.BUCKET_LEAD, 0.0)) - in_hand, rot, hook, max_lin=0.6)
        # Lift straight up. Pulling on round the arc instead drags the bucket across the table.
        return self._servo(s, self.lift_from + np.array([0.0, 0.0, 0.4]), rot, hook)


def load_expert(spec: TaskSpec, checkpoint: Path | None = None) -> DexArtScriptedExpert:
    from mbabench.suites.dexart import objects

    if spec.suite != "dexart":
        raise MbabenchError(f"{spec.id}: the DexArt scripted expert is for DexArt tasks")
    if checkpoint is not None:
        raise MbabenchError(f"{spec.id}: the scripted expert takes no checkpoint (got {checkpoint})")
    if os.environ.get(objects.ASSETS_ENV):
        raise MbabenchError(f"{spec.id}: the scripted DexArt expert knows the procedural objects only; unset "
                            f"{objects.ASSETS_ENV} or use the PPO expert")
    return DexArtScriptedExpert(spec)
