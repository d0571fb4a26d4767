"""Privileged scripted experts for Adroit (door, hammer, pen): the CPU stand-in for VRL3.

Why: DP3's Adroit demos come from VRL3 agents (docs/vrl3.md) whose checkpoints need VRL3's source to
unpickle, and VRL3 trained from scratch on a CPU stays at 0% (docs/measurements.md#adroit-experts). Like the DexArt scripted
expert, these controllers read the simulator's privileged state and act in the hand's own action
space (normalised joint-position targets), with the env's success rules and rewards untouched. It is
a **deviation**: VRL3's demos are RL rollouts; these are smoother and more uniform.

State: the expert keeps its own copy of the task's MuJoCo env and puts it, at every step, in the
state `obs["sim_state"]` describes (qpos, qvel and the reset's randomised model values,
`suites.adroit.set_sim_state`), so it needs nothing but the observation. It never steps its copy.

Arm control: Adroit's arm actuators are position servos whose equilibrium is 2.5x the control
(`gainprm` 500, `biasprm` -200), with gravity pulling the arm down and a soft forearm slide (ARTz,
200 N/m). The helper `_Arm` turns a palm target into joint targets by damped least-squares IK on a
scratch `MjData`, rate-limits them, adds gravity compensation (`qfrc_bias`) and, for the slide, a
PD term on the measured joint (its own servo alone is slow and underdamped).

Door (`DoorExpert`), in phases of the latch angle and the door hinge, all targets relative to the
handle site in the lever's rotating frame: the palm comes down on the lever near its tip and
presses it round past the latch's release angle (≈ 1.3 rad) to its stop; the hand backs off, rolls
its palm to face the lever (ARRz), puts the grasp site on the now vertical lever, curls the fingers
round it and pulls the handle along the door's arc; at 0.9 rad it lets go and the door swings on
past the 1.4 rad goal (the arm's reach ends near 1.3 rad).

Hammer (`HammerExpert`): the hammer always starts at the same pose (only the board's height is
randomised), so the grasp is open-loop: the arm pitches the palm down onto the handle, the fingers
and thumb close round it and the arm pitches back up, lifting the hammer. Its arm has only the two
forearm rotations, so from there the controller treats the head's striking face as a point fixed in
the palm (the grasp is rigid enough) and moves it by IK on ARRx/ARRy: ulnar deviation (WRJ1 at its
limit) turns the face toward the nail's axis, the face goes behind the nail head, then pushes
through it along the nail's axis, in one stroke, to past the goal (VRL3's agents learn their own
swing; the task, its success rule and the nail's 2.5 N friction are untouched).

Pen (`PenExpert`): sampling-based MPC, the route the issue suggested for in-hand reorientation (see
the class).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec

FINGER_FLEX = ("FFJ2", "FFJ1", "FFJ0", "MFJ2", "MFJ1", "MFJ0", "RFJ2", "RFJ1", "RFJ0", "LFJ2", "LFJ1", "LFJ0")


class _Arm:
    """Joint-position targets for one Adroit model: arm joints by IK on a site, any joint directly."""

    def __init__(self, model, data, arm_joints: tuple[str, ...], site: str = "S_grasp",
                 slide_kp: float = 4.0, slide_kd: float = 0.6, rate: float = 0.15):
        import mujoco

        self.m, self.d = model, data
        self.scratch = mujoco.MjData(model)
        self.site = model.site(site).id
        self.joints = [model.joint(j).id for j in arm_joints]
        self.dof = np.array([model.jnt_dofadr[j] for j in self.joints])
        self.qadr = np.array([model.jnt_qposadr[j] for j in self.joints])
        self.lo, self.hi = model.jnt_range[self.joints, 0], model.jnt_range[self.joints, 1]
        self.actuator = {int(model.actuator_trnid[a][0]): a for a in range(model.nu)}
        slide = np.array([model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE for j in self.joints])
        self.kp, self.kd = slide * slide_kp, slide * slide_kd
        self.rate = rate
        self.ctrl = np.zeros(model.nu)
        self.q_cmd: np.ndarray | None = None

    def start(self) -> None:
        """At an episode's first step: every servo holds the current joint values."""
        m, d = self.m, self.d
        for j, a in self.actuator.items():
            self.set_joint_target(j, float(d.qpos[m.jnt_qposadr[j]]))
        self.q_cmd = d.qpos[self.qadr].copy()

    def set_joint_target(self, joint: int | str, q: float) -> None:
        """Servo target of one joint, mapped through its actuator's gain and bias (q = -(g*ctrl + b0)/b1)."""
        j = self.m.joint(joint).id if isinstance(joint, str) else joint
        a = self.actuator[j]
        self.ctrl[a] = (-self.m.actuator_biasprm[a, 1] * q - self.m.actuator_biasprm[a, 0]) / self.m.actuator_gainprm[a, 0]

    def solve(self, target: np.ndarray, iters: int = 8, damping: float = 1e-4,
              held: tuple[int, np.ndarray] | None = None) -> np.ndarray:
        """Arm joint values that put the site at `target` (3,), from the current state (other joints fixed).
        `held` = (body, point in the body's frame) moves that point instead of the site (a held tool's tip)."""
        import mujoco

        m, s = self.m, self.scratch
        s.qpos[:] = self.d.qpos
        jac = np.zeros((3, m.nv))
        for _ in range(iters):
            mujoco.mj_kinematics(m, s)
            mujoco.mj_comPos(m, s)
            if held is None:
                point = s.site_xpos[self.site]
                mujoco.mj_jacSite(m, s, jac, None, self.site)
            else:
                body, local = held
                point = s.xpos[body] + s.xmat[body].reshape(3, 3) @ local
                mujoco.mj_jac(m, s, jac, None, point, body)
            J = jac[:, self.dof]
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(3), target - point)
            s.qpos[self.qadr] = np.clip(s.qpos[self.qadr] + dq, self.lo, self.hi)
        return s.qpos[self.qadr].copy()

    def reach(self, target: np.ndarray, held: tuple[int, np.ndarray] | None = None) -> None:
        """Servo the arm toward the IK solution for `target`, rate-limited, with gravity compensation."""
        q = self.solve(target, held=held)
        self.q_cmd = self.q_cmd + np.clip(q - self.q_cmd, -self.rate, self.rate)
        d = self.d
        q = self.q_cmd + self.kp * (self.q_cmd - d.qpos[self.qadr]) - self.kd * d.qvel[self.dof]
        for j, dof, v in zip(self.joints, self.dof, q):
            a = self.actuator[j]
            self.ctrl[a] = (-self.m.actuator_biasprm[a, 1] * v - self.m.actuator_biasprm[a, 0]
                            + d.qfrc_bias[dof]) / self.m.actuator_gainprm[a, 0]

    def action(self, act_mean: np.ndarray, act_rng: np.ndarray) -> np.ndarray:
        lo, hi = self.m.actuator_ctrlrange.T
        self.ctrl = np.clip(self.ctrl, lo, hi)
        return np.clip((self.ctrl - act_mean) / act_rng, -1.0, 1.0).astype(np.float32)


class _AdroitScripted:
    """Shared plumbing: the private env copy, state sync from `obs['sim_state']`, the action mapping."""

    needs_render = False  # acts on obs["sim_state"] only: demo generation may probe episodes without cameras
    arm_joints: tuple[str, ...] = ()
    rate = 0.15

    def __init__(self, spec: TaskSpec):
        from mbabench.suites.adroit import _v0_env_class

        self.spec = spec
        self.sim = _v0_env_class(spec)(reward_type="sparse")
        self.m, self.d = self.sim.model, self.sim.data
        self.arm = _Arm(self.m, self.d, self.arm_joints, rate=self.rate)
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self.phase = 0
        self.t_phase = 0

    def _sync(self, obs: dict) -> None:
        from mbabench.suites.adroit import set_sim_state

        if C.SIM_STATE not in obs:
            raise MbabenchError(f"{self.spec.id}: the scripted Adroit expert needs obs[{C.SIM_STATE!r}]")
        set_sim_state(self.sim, self.spec.name, np.asarray(obs[C.SIM_STATE], dtype=np.float64))

    def _next(self, phase: int) -> None:
        self.phase, self.t_phase = phase, self.t

    def act(self, obs: dict) -> np.ndarray:
        self._sync(obs)
        if self.t == 0:
            self.arm.start()
        self.control()
        self.t += 1
        return self.arm.action(self.sim.act_mean, self.sim.act_rng)

    def control(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.sim.close()


class DoorExpert(_AdroitScripted):
    """Press the lever round, grasp it, pull the door open (module docstring)."""

    arm_joints = ("ARTz", "ARRx", "ARRy")
    rate = 0.25  # max change of an arm joint target per policy step (rad or m)
    # Offsets of the palm's grasp site from the handle site, in the lever frame (along the lever,
    # world y, the lever's upper normal), for approach, contact and press.
    APPROACH = np.array([0.06, -0.02, 0.10])
    CONTACT = np.array([0.06, 0.0, 0.04])
    PRESS = np.array([0.06, 0.0, -0.2])
    RELEASED = 1.4  # latch angle (rad) past which the latch no longer holds the door (≈ 1.3 measured)
    BACK_OFF = np.array([0.0, -0.12, 0.03])  # world offset from the handle while the hand rolls
    ROLL = 1.57  # ARRz: palm facing -x, so the curled fingers wrap the vertical lever
    GRIP = np.array([0.0, -0.03, 0.0])  # grasp site on the lever (world offset from the handle site)
    FLEX = 1.0
    PULL = 0.45  # how far ahead along the door's arc the pull target runs (m): a stiff pull, the arm is soft
    RELEASE = 0.9  # door angle at which the hand lets go; the door's momentum opens it past 1.4 rad (the
    # arm cannot follow the handle that far: ARRy reaches its limit near 1.3 rad)

    def __init__(self, spec: TaskSpec):
        super().__init__(spec)
        m = self.m
        self.handle = m.site("S_handle").id
        self.grasp = m.site("S_grasp").id
        self.latch = m.jnt_qposadr[m.joint("latch").id]
        self.hinge = m.joint("door_hinge").id
        self.hinge_q = m.jnt_qposadr[self.hinge]

    def reset(self) -> None:
        super().reset()
        self.roll = 0.0

    def control(self) -> None:
        d, arm = self.d, self.arm
        hp, palm = d.site_xpos[self.handle].copy(), d.site_xpos[self.grasp]
        th = float(d.qpos[self.latch])
        lever = np.array([[np.cos(th), 0.0, -np.sin(th)], [0.0, 1.0, 0.0], [np.sin(th), 0.0, np.cos(th)]])
        since = self.t - self.t_phase
        roll, flex = 0.0, 0.0
        if self.phase == 0:  # above the lever, near its tip
            target = hp + self.APPROACH @ lever
            if np.linalg.norm(palm - target) < 0.03 or self.t > 20:
                self._next(1)
        elif self.phase == 1:  # down onto it
            target = hp + self.CONTACT @ lever
            if np.linalg.norm(palm - target) < 0.02 or since > 8:
                self._next(2)
        elif self.phase == 2:  # press it round, the target turning with the lever
            target = hp + self.PRESS @ lever
            if th > self.RELEASED or since > 40:
                self._next(3)
        elif self.phase == 3:  # back off and roll the palm toward the lever
            target, roll = hp + self.BACK_OFF, self.ROLL
            if since >= 6:
                self._next(4)
        elif self.phase == 4:  # grasp site onto the lever
            target, roll = hp + self.GRIP, self.ROLL
            if np.linalg.norm(palm - target) < 0.015 or since >= 8:
                self._next(5)
        elif self.phase == 5:  # curl the fingers round it
            target, roll, flex = hp + self.GRIP, self.ROLL, self.FLEX
            if since >= 4:
                self._next(6)
        elif self.phase == 6 and d.qpos[self.hinge_q] > self.RELEASE:  # let go: the door swings on
            self.hold = palm.copy()
            self._next(7)
            target, roll = self.hold, self.ROLL
        elif self.phase == 7:  # hold still, fingers open, while the door swings open
            target, roll = self.hold, self.ROLL
        else:  # pull along the door's arc
            axis, anchor = d.xaxis[self.hinge], d.xanchor[self.hinge]
            radial = hp - anchor
            radial[2] = 0.0
            tangent = np.cross(axis, radial)
            tangent /= np.linalg.norm(tangent) + 1e-9
            target, roll, flex = hp + self.GRIP + self.PULL * tangent, self.ROLL, self.FLEX
        self.roll += float(np.clip(roll - self.roll, -0.15, 0.15))
        arm.set_joint_target("ARRz", self.roll)
        for j in FINGER_FLEX:
            arm.set_joint_target(j, flex)
        arm.reach(target)


class HammerExpert(_AdroitScripted):
    """Grasp the handle from above, lift, turn the head's face toward the nail and drive it in (module docstring)."""

    arm_joints = ("ARRx", "ARRy")  # IK on the hammer's face; the wrist is set directly
    rate = 0.08
    DOWN, LIFT = 0.2, -0.2  # ARRx: palm onto the handle (the hammer always starts at the same pose), lifted
    FLEX = 1.2  # finger curl round the handle
    THUMB = {"THJ4": 0.5, "THJ3": 1.0, "THJ1": 0.3, "THJ0": -0.5}
    ULNAR = -0.52  # WRJ1 at its limit: turns the face toward +x, along the nail
    FACE = np.array([-0.24, 0.0, -0.04])  # centre of the head's striking face, in the hammer's frame
    FLEXION = 0.0  # WRJ0
    BACK, THROUGH = 0.1, 0.08  # pre-strike distance behind the nail head; how far past the goal to drive

    def __init__(self, spec: TaskSpec):
        super().__init__(spec)
        m, sim = self.m, self.sim
        self.palm = m.body("palm").id
        self.hammer = sim.obj_body_id
        self.nail_head, self.goal = sim.target_obj_site_id, sim.goal_site_id
        self.board = sim.target_body_id

    def control(self) -> None:
        d, arm, t = self.d, self.arm, self.t
        since = t - self.t_phase
        for j in FINGER_FLEX:
            arm.set_joint_target(j, self.FLEX * float(np.clip((t - 10) / 6, 0.0, 1.0)))
        if t >= 10:
            for j, v in self.THUMB.items():
                arm.set_joint_target(j, v)
        if self.phase == 0:  # palm down onto the handle, then the fingers close
            arm.set_joint_target("ARRx", self.DOWN * min(t / 8, 1.0))
            if t >= 20:
                self._next(1)
            return
        if self.phase == 1:  # lift
            arm.set_joint_target("ARRx", self.DOWN + (self.LIFT - self.DOWN) * min(since / 10, 1.0))
            if since >= 15:
                arm.start()  # IK from here on starts from the measured arm joints
                self.arm.set_joint_target("WRJ1", 0.0)
                self._next(2)
            return
        # the face centre, as a point fixed in the palm's frame (the grasp is rigid enough)
        R_h = d.xmat[self.hammer].reshape(3, 3)
        face = d.xpos[self.hammer] + R_h @ self.FACE
        R_p = d.xmat[self.palm].reshape(3, 3)
        held = (self.palm, R_p.T @ (face - d.xpos[self.palm]))
        push = -d.xmat[self.board].reshape(3, 3)[:, 2]  # into the board, along the nail
        head = d.site_xpos[self.nail_head]
        self.arm.set_joint_target("WRJ1", self.ULNAR * min(since / 8, 1.0) if self.phase == 2 else self.ULNAR)
        self.arm.set_joint_target("WRJ0", self.FLEXION)
        if self.phase == 2:  # face behind the nail head
            target = head - self.BACK * push
            if (since > 8 and np.linalg.norm(face - target) < 0.015) or since > 25:
                self._next(3)
        else:  # drive it in
            target = d.site_xpos[self.goal] + self.THROUGH * push
        arm.reach(target, held=held)


class PenExpert(_AdroitScripted):
    """Sampling-based MPC (MPPI over `samples` open-loop action sequences of `horizon` policy steps) on
    the pen task's own model, through `mujoco.rollout`; cost per policy step: 1 - cos(pen axis, target
    axis) + distance from the hand's ball + a penalty below `Z_MIN` (the pen falling off the hand)."""

    # Chosen on attempts 0-9 of seed 0 (successes that end with the pen dropped not counted): the old
    # (12 samples, 10 steps, sigma 0.3, full-rate model) 4/10; with the planning model at twice the
    # timestep, 24 samples 5/10, 36 samples 4/10, 24 samples + sigma 0.4 5/10, 48 samples + sigma 0.4
    # 7/10; worse: smooth (knot-interpolated) noise 3/10, horizon 16-20 2-3/10, an alignment hinge cost
    # + pen angular-velocity cost 1/10, W_DIST 8 3/10, W_VEL 1 at most 3/10. Earlier (8 episodes, full-rate
    # model): (16, 6) 1/8, (12, 10) 2/8, sigma 0.2 0/8.
    samples, horizon, sigma, temperature = 48, 10, 0.4, 0.02
    # The planning model's timestep is `coarsen` x the env's (5 instead of 10 physics steps per policy
    # step): half the cost per rollout, close enough to the env's contacts to plan with; the episode
    # itself always runs the env's own model.
    coarsen = 2
    W_DIST, Z_MIN, W_LOW, W_DROP, W_VEL = 4.0, 0.18, 20.0, 10.0, 0.3

    def __init__(self, spec: TaskSpec):
        import copy

        import mujoco

        super().__init__(spec)
        m, sim = self.m, self.sim
        self.rollout_data, self.fk = mujoco.MjData(m), mujoco.MjData(m)
        self.state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.substeps = spec.action_repeat * sim.frame_skip
        self.plan_model = copy.copy(m)  # physics only: the costs read positions through `fk` on the synced model
        self.plan_model.opt.timestep = m.opt.timestep * self.coarsen
        self.pen_dof = [m.jnt_dofadr[m.joint(j).id] for j in ("OBJTx", "OBJTy", "OBJTz")]

    def reset(self) -> None:
        super().reset()
        self.nominal = np.zeros((self.horizon, self.m.nu))
        self.rng = None

    def _costs(self, states: np.ndarray) -> np.ndarray:
        """(K, nstate) physics states -> (K,) step costs."""
        import mujoco

        m, s, sim = self.m, self.fk, self.sim
        out = np.empty(len(states))
        for i, state in enumerate(states):
            mujoco.mj_setState(m, s, state, self.state_spec)
            mujoco.mj_kinematics(m, s)
            pen = s.site_xpos[sim.obj_t_site_id] - s.site_xpos[sim.obj_b_site_id]
            tar = s.site_xpos[sim.tar_t_site_id] - s.site_xpos[sim.tar_b_site_id]
            cos = float(pen @ tar) / (np.linalg.norm(pen) * np.linalg.norm(tar))
            z = float(s.xpos[sim.obj_body_id][2])
            dist = float(np.linalg.norm(s.xpos[sim.obj_body_id] - s.site_xpos[sim.eps_ball_site_id]))
            out[i] = (1.0 - cos + self.W_DIST * dist + self.W_LOW * max(0.0, self.Z_MIN - z)
                      + self.W_DROP * (z < 0.1) + self.W_VEL * float(np.linalg.norm(s.qvel[self.pen_dof])))
        return out

    def act(self, obs: dict) -> np.ndarray:
        import zlib

        import mujoco
        import mujoco.rollout

        self._sync(obs)
        if self.rng is None:  # deterministic per initial state: the same episode always gets the same actions
            self.rng = np.random.default_rng(zlib.crc32(np.asarray(obs[C.SIM_STATE]).tobytes()))
        m, sim = self.m, self.sim
        state = np.empty(mujoco.mj_stateSize(m, self.state_spec))
        mujoco.mj_getState(m, self.d, state, self.state_spec)
        noise = self.rng.standard_normal((self.samples, self.horizon, m.nu)) * self.sigma
        noise[0] = 0.0  # the nominal itself
        plans = np.clip(self.nominal[None] + noise, -1.0, 1.0)
        sub = self.substeps // self.coarsen
        ctrl = np.repeat(sim.act_mean + plans * sim.act_rng, sub, axis=1)
        states, _ = mujoco.rollout.rollout(self.plan_model, self.rollout_data, state, ctrl)
        ends = states[:, sub - 1::sub]  # the state after each policy step
        cost = self._costs(ends.reshape(-1, ends.shape[-1])).reshape(self.samples, self.horizon)
        total = cost @ np.linspace(0.5, 1.5, self.horizon)  # later steps weigh more
        weights = np.exp(-(total - total.min()) / self.temperature)
        plan = np.tensordot(weights / weights.sum(), plans, axes=1)
        self.nominal = np.concatenate([plan[1:], plan[-1:]])
        self.t += 1
        return plan[0].astype(np.float32)


EXPERTS = {"door": DoorExpert, "hammer": HammerExpert, "pen": PenExpert}


def load_expert(spec: TaskSpec, checkpoint: Path | None = None) -> _AdroitScripted:
    if spec.suite != "adroit":
        raise MbabenchError(f"{spec.id}: the Adroit scripted expert is for Adroit tasks")
    if checkpoint is not None:
        raise MbabenchError(f"{spec.id}: the scripted expert takes no checkpoint (got {checkpoint})")
    return EXPERTS[spec.name](spec)
