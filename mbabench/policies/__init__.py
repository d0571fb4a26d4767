"""Policies: DP, DP3 and MBA on either. The registry is a plain dict from policy id to constructor.

A constructor takes `(action_dim, agent_pos_dim, profile, **inputs)` where `profile` has `dp`, `dp3`
and `mba` config sections (`mbabench.profiles.Profile`) and `inputs` are the task's observation
settings (`imagined_points`, `point_cloud_norm`, from tasks.yaml; DP ignores them), and returns a
module with the policy contract of `mbabench.policies.policy`.
"""

from __future__ import annotations

from mbabench.errors import MbabenchError
from mbabench.policies.dp import build_dp
from mbabench.policies.dp3 import build_dp3
from mbabench.policies.mba import MotionBeforeAction

POLICIES = {
    "dp": lambda a, s, p, **kw: build_dp(a, s, p.dp, **kw),
    "dp_mba": lambda a, s, p, **kw: MotionBeforeAction(build_dp(a, s, p.dp, **kw), p.mba),
    "dp3": lambda a, s, p, **kw: build_dp3(a, s, p.dp3, **kw),
    "dp3_mba": lambda a, s, p, **kw: MotionBeforeAction(build_dp3(a, s, p.dp3, **kw), p.mba),
}


def uses_object_motion(policy_id: str) -> bool:
    return policy_id.endswith("_mba")


def build_policy(policy_id: str, action_dim: int, agent_pos_dim: int, profile, *, imagined_points: bool = False,
                 point_cloud_norm: str = "limits"):
    """The policy `policy_id` for a task with these action / agent_pos widths, configured by `profile`."""
    if policy_id not in POLICIES:
        raise MbabenchError(f"unknown policy {policy_id!r}; expected one of {', '.join(POLICIES)}")
    return POLICIES[policy_id](action_dim, agent_pos_dim, profile, imagined_points=imagined_points,
                               point_cloud_norm=point_cloud_norm)


def build_task_policy(policy_id: str, spec, profile):
    """`build_policy` for a task (a `mbabench.tasks.TaskSpec`): its widths and observation settings."""
    return build_policy(policy_id, spec.action_dim, spec.agent_pos_dim, profile, imagined_points=spec.imagined_points,
                        point_cloud_norm=spec.point_cloud_norm)
