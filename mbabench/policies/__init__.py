"""Policies: DP, DP3, MBA on either, and policies from installed packages (`registry`).

A constructor takes `(action_dim, agent_pos_dim, profile, **inputs)` where `profile` has `dp`, `dp3`
and `mba` config sections (`mbabench.profiles.Profile`, plus one per plug-in with settings) and
`inputs` are the task's observation settings (`imagined_points`, `point_cloud_norm`, from tasks.yaml;
DP ignores them), and returns a module with the policy contract of `mbabench.policies.policy`.
"""

from __future__ import annotations

from mbabench.policies.mba import MBAHost, MotionBeforeAction
from mbabench.policies.registry import (MBA_SUFFIX, PolicySpec, builtin_names, builtin_specs, plugin_sections, get_registry,
                                        reset_registry, resolve_policy)

# The built-in policies' constructors (the registry serves these and every plug-in).
POLICIES = {name: spec.build for name, spec in builtin_specs().items()}

__all__ = ["MBA_SUFFIX", "POLICIES", "MBAHost", "MotionBeforeAction", "PolicySpec", "build_policy", "build_task_policy",
           "check_task_policy",
           "builtin_names", "plugin_sections", "policy_name", "get_registry", "reset_registry", "resolve_policy",
           "uses_object_motion"]


def uses_object_motion(policy_id: str) -> bool:
    """Whether the policy trains on the demos' object motion (the +MBA variants)."""
    return resolve_policy(policy_id).object_motion


def policy_name(policy_id: str) -> str:
    """A name or a `package.module:NAME` reference -> the registered name (what run folders are named by)."""
    return resolve_policy(policy_id).name


def build_policy(policy_id: str, action_dim: int, agent_pos_dim: int, profile, *, imagined_points: bool = False,
                 point_cloud_norm: str = "limits", num_points: int | None = None):
    """The policy `policy_id` for a task with these action / agent_pos widths, configured by `profile`.

    A plug-in (or its +MBA variant) is first exercised on a tiny batch with the task's `num_points`
    (`contract.check_contract`), once per name, task shape and profile in a process; the built-ins are
    not (their tests hold them to the contract)."""
    spec = resolve_policy(policy_id)
    inputs = dict(imagined_points=imagined_points, point_cloud_norm=point_cloud_norm)
    _check_plugin(spec, action_dim, agent_pos_dim, profile, inputs, num_points)
    return spec.build(action_dim, agent_pos_dim, profile, **inputs)


def _check_plugin(spec: PolicySpec, action_dim: int, agent_pos_dim: int, profile, inputs: dict, num_points: int | None) -> None:
    reg = get_registry()
    if spec.builtin:
        return
    from mbabench.profiles import profile_json

    checked = (spec.name, action_dim, agent_pos_dim, num_points, tuple(sorted(inputs.items())), profile_json(profile))
    if checked in reg.checked:
        return
    from mbabench.policies.contract import POINTS, check_contract

    where = f"policy plug-in {spec.name!r} from package {spec.package}"
    check_contract(lambda: spec.build(action_dim, agent_pos_dim, profile, **inputs), where, action_dim, agent_pos_dim,
                   spec.object_motion, pc_channels=6 if profile.dp3.use_pc_color else 3, points=num_points or POINTS)
    reg.checked.add(checked)


def check_task_policy(policy_id: str, spec, profile) -> None:
    """The contract check `build_task_policy` makes, without building the policy a run trains: a sweep
    makes it for each plug-in before any run starts."""
    inputs = dict(imagined_points=spec.imagined_points, point_cloud_norm=spec.point_cloud_norm)
    for points in _point_counts(spec, profile):
        _check_plugin(resolve_policy(policy_id), spec.action_dim, spec.agent_pos_dim, profile, inputs, points)


def _point_counts(spec, profile) -> tuple[int, ...]:
    """The cloud sizes a run's policy meets: the task's (its demos) and, when `eval.num_points` sets
    another, the evaluation's."""
    evaluated = profile.eval.num_points
    return (spec.num_points,) if evaluated in (None, spec.num_points) else (spec.num_points, evaluated)


def build_task_policy(policy_id: str, spec, profile):
    """`build_policy` for a task (a `mbabench.tasks.TaskSpec`): its widths and observation settings."""
    check_task_policy(policy_id, spec, profile)  # at the evaluation's point count too (a no-op for the built-ins)
    return build_policy(policy_id, spec.action_dim, spec.agent_pos_dim, profile, imagined_points=spec.imagined_points,
                        point_cloud_norm=spec.point_cloud_norm, num_points=spec.num_points)
