"""`mbabench policies`: every registered policy, built for one task at one profile, with its parameter count
(after `profiles` in the import order: it builds policies with a resolved profile)."""

from __future__ import annotations

from mbabench.errors import MbabenchError


def list_policies(profile: str, task: str) -> tuple[list[dict], list[str]]:
    """(one row per policy: name, parameters, package, version, description; the plug-ins refused, one line each).

    Building a policy of the `paper` profile takes a few seconds (DP3's 255M parameters)."""
    import torch

    from mbabench.policies import build_task_policy, get_registry
    from mbabench.profiles import resolve_profile
    from mbabench.tasks import get_task

    reg = get_registry()
    prof, spec = resolve_profile(profile), get_task(task)
    rows, failures = [], list(reg.failures.values())
    for name, p in list(reg.specs.items()):
        try:
            with torch.random.fork_rng(devices=[]):
                n = sum(x.numel() for x in build_task_policy(name, spec, prof).parameters())
        except MbabenchError as e:
            failures.append(str(e))
            continue
        rows.append(dict(policy=name, parameters=n, package=p.package, version=p.version, description=p.description))
    return rows, failures


def policies_table(rows: list[dict], profile: str, task: str):
    """`list_policies`' rows as the table `mbabench policies` prints."""
    from rich.table import Table

    table = Table(title=f"policies ({profile} profile, sized for {task})")
    for col in ("policy", "parameters", "package", "version", "description"):
        table.add_column(col, justify="right" if col == "parameters" else "left")
    for r in rows:
        table.add_row(r["policy"], f"{r['parameters']:,}", r["package"], r["version"], r["description"])
    return table
