"""The sweep plan: tasks x policies x demo seeds x seeds expanded into run keys with a deterministic identity.

A plan is data, not a process: the local and Ray executors consume the same list of `RunKey`s, and
each key names its run folder (`results.RunKey.folder`), so re-running a command finds its runs
again.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from pathlib import Path

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.results import HARDWARE_NOT_RECORDED, RunKey, RunResult, is_done
from mbabench.tasks import TaskSpec, select_tasks, split_commas

# Profiles the trainer knows; `mbabench.profiles` is the authority when it is importable.
FALLBACK_PROFILES = ("paper", "cpu", "smoke")


@dataclasses.dataclass(frozen=True)
class Plan:
    """Every run of one sweep command, in a stable order (task, policy, demo seed, seed)."""

    runs: tuple[RunKey, ...]
    tasks: tuple[TaskSpec, ...]
    out: Path

    def __len__(self) -> int:
        return len(self.runs)

    def folder(self, key: RunKey) -> Path:
        return key.folder(self.out)

    def settings_differences(self, key: RunKey, overrides: dict | None) -> list[str]:
        """How the settings the run's folder was made with (its config.json) differ from these `overrides`' ([] before
        the run first started): run folders are not named by `--set` values, so a sweep compares them."""
        if not (self.folder(key) / C.RUN_CONFIG).exists():
            return []
        from mbabench.profiles import stored_profile_differences, task_profile

        spec = next(t for t in self.tasks if t.id == key.task)
        return stored_profile_differences(self.folder(key), task_profile(spec, key.profile, overrides))

    def pending(self) -> list[RunKey]:
        """Runs without a result.json (not done yet, whatever their recorded state)."""
        return [k for k in self.runs if not is_done(self.folder(k))]


def parse_policies(value: str | None) -> list[str]:
    """`dp3,dp3_mba` -> ["dp3", "dp3_mba"]; `all` or None -> the four built-in policies (whatever plug-ins
    are installed, so that `all` means the same grid everywhere). A plug-in is named like a built-in, or
    as `package.module:NAME` (`NAME_mba` for its +MBA variant), which becomes its name."""
    from mbabench.policies import policy_name
    from mbabench.policies.registry import builtin_names

    names = split_commas(value) or ["all"]
    names = [p for n in names for p in (builtin_names() if n == "all" else [n])]  # `all,flow`: the built-ins and a plug-in
    return list(dict.fromkeys(policy_name(n) for n in names))


MAX_SEEDS = 1000  # seeds one --seeds may name (the paper's protocol uses 3)


def parse_seeds(value: str | None, default: tuple[int, ...] = (0, 1, 2), option: str = "--seeds",
                maximum: int = C.MAX_SEED) -> list[int]:
    """`0,1,2` or a range `0-2` -> [0, 1, 2]. The paper's protocol uses seeds 0, 1, 2 (and one demo set)."""
    if value is None:
        return list(default)
    seeds: list[int] = []
    for part in split_commas(value):
        lo, sep, hi = part.partition("-")
        try:
            bounds = (int(lo), int(hi)) if sep else (int(part), int(part))
        except ValueError:
            raise MbabenchError(f"bad seed {part!r}: use integers like 0,1,2 or a range 0-2") from None
        if bounds[1] < bounds[0]:
            raise MbabenchError(f"bad seed range {part!r}: it ends below its start (write {hi}-{lo})")
        if bounds[0] < 0 or bounds[1] > maximum:
            raise MbabenchError(f"bad seed {part!r}: {option} takes integers from 0 to {maximum}")
        if bounds[1] - bounds[0] >= MAX_SEEDS:  # checked before the range is built: 0-100000000 would fill memory
            raise MbabenchError(f"bad seed range {part!r}: more than {MAX_SEEDS} seeds in one sweep")
        seeds.extend(range(bounds[0], bounds[1] + 1))
    if not seeds:
        raise MbabenchError(f"{option} is empty")
    return list(dict.fromkeys(seeds))


def known_profiles() -> tuple[str, ...]:
    try:
        from mbabench import profiles
    except ImportError:
        return FALLBACK_PROFILES
    return tuple(profiles.PROFILES)


def check_profile(profile: str, overrides: dict | None = None) -> str:
    """Fail before any run starts: unknown profile, or an override the profile cannot take."""
    valid = known_profiles()
    if profile not in valid:
        raise MbabenchError(f"unknown profile {profile!r}; valid: {', '.join(valid)}")
    if overrides:
        from mbabench.profiles import resolve_profile

        resolve_profile(profile, overrides)
    return profile


def parse_demo_seeds(value: str | None) -> list[int]:
    """--demo-seeds in --seeds' syntax; default [0], the one demo set per task the paper trains every seed on."""
    return parse_seeds(value, default=(0,), option="--demo-seeds", maximum=C.MAX_DEMO_SEED)


def make_plan(*, suite: str | None = None, group: str | None = None, tasks: str | None = None,
              policies: str | None = None, seeds: str | None = None, profile: str = "smoke",
              out: Path | str = Path(C.DEFAULT_OUT), overrides: dict | None = None, demo_seeds: str | None = None) -> Plan:
    """Expand the CLI filters into a plan. Without --suite/--tasks, nothing is selected (no accidental 684 runs)."""
    if suite is None and tasks is None:
        raise MbabenchError("give --suite (metaworld, adroit, dexart or all) or --tasks")
    chosen = select_tasks(suite=suite, group=group, tasks=tasks)
    pols = parse_policies(policies)
    seed_list = parse_seeds(seeds)
    demo_list = parse_demo_seeds(demo_seeds)
    check_profile(profile, overrides)
    runs = tuple(RunKey(t.id, p, profile, s, d) for t in chosen for p in pols for d in demo_list for s in seed_list)
    return Plan(runs=runs, tasks=tuple(chosen), out=Path(out))


def combined(grids) -> Plan:
    """The runs of several (plan, overrides) grids, a study's, as one plan in the first grid's folder: what a
    dry run shows and a sweep's outcome counts."""
    return Plan(runs=tuple(k for p, _ in grids for k in p.runs),
                tasks=tuple({t.id: t for p, _ in grids for t in p.tasks}.values()), out=grids[0][0].out)


@dataclasses.dataclass(frozen=True)
class Estimate:
    """Expected wall time of the runs still to do, and where the per-run figure came from."""

    runs_todo: int
    seconds_per_run: float | None
    wall_seconds: float | None
    basis: str  # human-readable: which finished runs the figure is measured on

    def wall_at(self, slots: int) -> float | None:
        """The wall time with `slots` runs at a time: runs are independent and similar in size, so they
        go in waves (e.g. the runs other sweeps have in flight now, next to --workers)."""
        if self.seconds_per_run is None:
            return None
        return self.seconds_per_run * math.ceil(self.runs_todo / max(1, slots))


def _finished_runs(out: Path, profile: str) -> list[RunResult]:
    """The readable results of finished runs of `profile` found under `out`."""
    if not out.is_dir():
        return []
    runs = []
    for path in out.glob(f"*/*/*/{profile}/seed*/result.json"):
        try:
            runs.append(RunResult.read(path.parent))
        except MbabenchError:
            continue
    return runs


def estimate(plan: Plan, workers: int = 1, progress=None) -> Estimate:
    """Estimate the remaining wall time from finished runs of the same profile (same suite and policy first).

    Run time depends on the machine far more than on anything in the profile, so the estimate is
    measured, never guessed: with no finished run of this profile yet, it says so. A started run
    counts only its epochs still to train (`progress.RunProgress.fraction_done`); `progress` is the
    plan's `progress.plan_progress` when the caller has read it already (the dry run shows it too).
    """
    from mbabench.sweep.progress import plan_progress

    progress = {p.key: p for p in (progress if progress is not None else plan_progress(plan.runs, plan.out))}
    todo = [k for k in plan.runs if progress[k].status != "done"]
    if not todo:
        return Estimate(0, None, 0.0, "nothing left to run")
    profile = todo[0].profile
    finished = _finished_runs(plan.out, profile)
    times: dict[tuple[str, str], list[float]] = {}  # (suite, policy) -> wall times
    for r in finished:
        times.setdefault((r.task.split("/")[0], r.policy), []).append(float(r.wall_time_s))
    every = [t for ts in times.values() for t in ts]
    if not every:
        return Estimate(len(todo), None, None, f"no finished '{profile}' run under {plan.out} to measure from")
    total = 0.0
    started = 0
    for key in todo:
        own = times.get((key.task.split("/")[0], key.policy))
        left = 1.0 - progress[key].fraction_done
        started += left < 1.0
        total += (statistics.median(own) if own else statistics.median(every)) * left
    per_run = total / len(todo)
    # what the runs measured ran on: a GPU sweep estimated from CPU pilots (or the reverse) says so
    hardware = sorted({r.hardware or HARDWARE_NOT_RECORDED for r in finished})
    basis = f"median of {len(every)} finished '{profile}' run(s) under {plan.out}, on {'; '.join(hardware)}"
    if started:
        basis += f"; only the epochs left of {started} started run(s)"
    est = Estimate(len(todo), per_run, None, basis)
    return dataclasses.replace(est, wall_seconds=est.wall_at(workers))
