"""Simulator adapters. Each suite module is imported lazily, so `mbabench tasks` never loads a simulator."""

from __future__ import annotations

import importlib

from mbabench.tasks import TaskSpec, get_task

_MODULES = {"metaworld": "mbabench.suites.metaworld", "adroit": "mbabench.suites.adroit", "dexart": "mbabench.suites.dexart"}


def make_env(task: TaskSpec | str, seed: int | None = None, **kwargs):
    """Build the gymnasium env of any task (see `mbabench.suites.base` for the contract)."""
    from mbabench.suites.base import load_torch_compiler_first

    spec = get_task(task) if isinstance(task, str) else task
    load_torch_compiler_first()
    return suite_module(spec).make_env(spec, seed=seed, **kwargs)


def suite_module(spec: TaskSpec):
    """The adapter module of `spec`'s suite (its demo filter, env options, `PROTOCOLS`), imported now."""
    return importlib.import_module(_MODULES[spec.suite])


def env_protocols(spec: TaskSpec) -> tuple[str, ...]:
    """The `protocol` values the suite's env takes (its module's `PROTOCOLS`)."""
    return tuple(suite_module(spec).PROTOCOLS)
