"""Named studies: a YAML file that fixes a sweep's grids, profile, overrides and results folder.

`mbabench sweep --study mba-cpu` reads `studies/mba-cpu.yaml` and runs exactly what the equivalent
plain sweeps would (`sweep --tasks … --policies … --seeds … --profile … --set …` per grid, `--out`
the study's folder): a study is only a name for those commands, so its runs land in the same run
folders (the key has no study in it) and resume the same way. Only the order differs: grid by grid,
each grid seed by seed (`seed_major`). The format:

    name: mba-cpu                 # must match the file name
    description: free text
    profile: cpu                  # paper, cpu or smoke
    out: results/mba-cpu          # the results folder (run folders, then the report's files)
    reuse: [results/mba-cpu/summary.parquet]   # optional: summaries whose finished runs count as done
    overrides:                    # profile overrides for every grid, as --set FIELD=VALUE
      training.num_epochs: 81
    grids:                        # each one a tasks x policies x seeds grid
      - tasks: [metaworld/disassemble, metaworld/dial-turn]
        policies: [dp3, dp3_mba]
        seeds: [0, 1, 2]
        demo_seeds: [0, 1, 2]     # optional (default [0]): demo sets, each its own store (generate-demos --seed)
        overrides: {}             # optional: on top of the study's, for this grid only
        label: primary            # optional: a task set the report analyses on its own (endpoints)

Override values are turned into the strings `--set` would pass, so a study run and a plain-sweep run
receive identical overrides. Any other key, a missing key or a wrong type is a one-line error.

Finished runs are known from two places: a run folder with its result.json, or a row of a committed
summary.parquet (the one `mbabench report` writes). The summaries a study reads are its `reuse` list
(runs of the same schedule made by another study, taken over unchanged) and its own `<out>/summary.parquet`,
so a study resumes on a machine that holds none of its earlier run folders: the runs already in a
committed summary are never re-run, and `report --study` merges those rows with the run folders it finds.
A reused row must have been trained and scored with the grid's schedule (its epochs and evaluation set),
or the study is refused. A run's key includes its demo seed: a summary row without a `demo_seed` column
(written before demo sets were an axis) is a demo-seed-0 run and stands for no other demo set.

`report --study` takes from a study (`Study.report_inputs`) its folder, profile, runs and task sets, and how many
of its runs have finished, which every caption of an unfinished study states.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import load_yaml, read_parquet
from mbabench.results import RunKey, eval_set_label, is_done
from mbabench.sweep.plan import Plan, check_profile, make_plan, parse_demo_seeds, parse_policies, parse_seeds
from mbabench.tasks import split_commas

STUDY_DIR = "studies"
SUMMARY_FILE = "summary.parquet"  # what `mbabench report` writes into a results folder
REPO_STUDIES = Path(__file__).resolve().parents[2] / STUDY_DIR  # the repository's studies/ (editable install)
_KEYS = {"name", "description", "profile", "out", "reuse", "overrides", "grids"}
_GRID_KEYS = {"tasks", "policies", "seeds", "demo_seeds", "overrides", "label"}


@dataclasses.dataclass(frozen=True)
class Grid:
    tasks: tuple[str, ...]
    policies: tuple[str, ...]
    seeds: tuple[int, ...]
    overrides: dict  # the study's overrides with this grid's on top (strings, as from --set)
    label: str = ""  # names a task set the report analyses on its own (the first label: the primary endpoint)
    demo_seeds: tuple[int, ...] = (0,)  # demo sets (generate-demos --seed); 0 alone: one per task, as the paper


@dataclasses.dataclass(frozen=True)
class StudyReport:
    """What `report --study` reports: the study's runs, where they are, and how many of them have finished."""

    name: str
    asked: str  # the study as the command named it (a name or a file)
    results: Path
    profile: str
    runs: tuple[RunKey, ...]
    finished: int
    extra_summaries: list[Path]  # summaries holding finished runs that have no run folder under `results`
    task_sets: dict[str, list[str]]

    @property
    def scope(self) -> str:
        """For every caption of ours: a table of an unfinished study says it is one."""
        if self.finished == len(self.runs):
            return f"study {self.name}, all {self.finished} runs"
        return f"study {self.name}: INTERIM, {self.finished} of its {len(self.runs)} runs finished"

    @property
    def console_line(self) -> str:
        hint = f" (`mbabench sweep --study {self.asked} --dry-run` shows the others)"
        return self.scope + ("" if self.finished == len(self.runs) else hint)

    def build_args(self) -> dict:
        """The arguments of `report.build` that restrict it to the study's runs and add its endpoints."""
        return dict(scope=self.scope, extra_summaries=self.extra_summaries, task_sets=self.task_sets,
                    only_runs={(k.task, k.policy, k.profile, k.seed, k.demo_seed) for k in self.runs})


@dataclasses.dataclass(frozen=True)
class Study:
    name: str
    path: Path
    description: str
    profile: str
    out: Path
    grids: tuple[Grid, ...]
    reuse: tuple[Path, ...] = ()  # summaries of earlier studies whose runs of the same schedule count as done

    def summaries(self, out: Path | str | None = None) -> list[Path]:
        """The summary files whose runs are this study's finished runs: `reuse`, then its own committed one."""
        own = Path(out if out is not None else self.out) / SUMMARY_FILE
        return [*self.reuse, *([own] if own.is_file() else [])]

    def task_sets(self) -> dict[str, list[str]]:
        """Labelled grids' tasks by label, in file order (the report's endpoints; {} without labels)."""
        sets: dict[str, list[str]] = {}
        for g in self.grids:
            if g.label:
                sets.setdefault(g.label, [])
                sets[g.label] += [t for t in g.tasks if t not in sets[g.label]]
        return sets

    def runs(self) -> list[RunKey]:
        return [k for plan, _ in self.plans() for k in plan.runs]

    def reused(self, out: Path | str | None = None) -> dict[RunKey, Path]:
        """The study's runs that a summary file records as finished, with the file; checked against the grid's
        schedule, so a run of another schedule is never counted as this study's."""
        wanted = {k: (plan, overrides) for plan, overrides in self.plans() for k in plan.runs}
        found: dict[RunKey, Path] = {}
        for path in self.summaries(out):
            for key, epochs, evals in _summary_runs(path):
                if key not in wanted or key in found:
                    continue
                plan, overrides = wanted[key]
                _check_schedule(path, key, epochs, evals, plan, overrides)
                found[key] = path
        return found

    def report_inputs(self, results: Path | None = None, profile: str | None = None,
                      from_summary: Path | None = None, asked: str | None = None) -> StudyReport:
        """The study's report: its runs under `results` (default its folder; its own and reused summaries count)
        or, with `from_summary`, those that summary holds; `profile`, if given, must be the study's."""
        if profile is not None and profile != self.profile:
            raise MbabenchError(f"study {self.name!r} is profile {self.profile!r}, not {profile!r}")
        results = results if results is not None else self.out  # elsewhere: the run folders moved (`sweep --out`)
        runs, extra = tuple(self.runs()), []
        if from_summary is not None:
            held = {key for key, _, _ in _summary_runs(from_summary)}
            finished = sum(k in held for k in runs)
        else:  # run folders, and the runs of the summaries the study reuses (its own committed one included)
            reused = self.reused(results)
            extra = sorted(set(reused.values()), key=str)
            finished = sum(is_done(k.folder(results)) or k in reused for k in runs)
        return StudyReport(self.name, asked or self.name, Path(results), self.profile, runs, finished, extra,
                           self.task_sets())

    def pending_plans(self, out: Path | str | None = None, **filters) -> tuple[list[tuple[Plan, dict]], int]:
        """`plans(out, **filters)` without the runs a summary file records as finished, and how many those were.
        Grids left empty are dropped (the list is empty once every selected run is done)."""
        done = self.reused(out)
        kept, skipped = [], 0
        for plan, overrides in self.plans(out=out, **filters):
            runs = tuple(k for k in plan.runs if k not in done)
            skipped += len(plan.runs) - len(runs)
            if runs:
                kept.append((dataclasses.replace(plan, runs=runs), overrides))
        return kept, skipped

    def plans(self, out: Path | str | None = None, tasks: str | None = None, policies: str | None = None,
              seeds: str | None = None, extra_overrides: dict | None = None,
              demo_seeds: str | None = None) -> list[tuple[Plan, dict]]:
        """(plan, overrides) per grid, as `make_plan` builds them for the equivalent plain sweep; `tasks`,
        `policies`, `seeds`, `demo_seeds` (CLI syntax) keep only those runs (a pilot: `--seeds 0`),
        `extra_overrides` (--set) go on top of the study's. Grids the filters empty are left out."""
        keep_tasks = set(split_commas(tasks)) if tasks is not None else None
        keep_policies = set(parse_policies(policies)) if policies is not None else None
        keep_seeds = set(parse_seeds(seeds)) if seeds is not None else None
        keep_demos = set(parse_demo_seeds(demo_seeds)) if demo_seeds is not None else None
        if keep_tasks is not None:
            unknown = keep_tasks - {t for g in self.grids for t in g.tasks}
            if unknown:
                raise MbabenchError(f"study {self.name!r} has no task {', '.join(sorted(unknown))}")
        out_plans = []
        for g in self.grids:
            ts = [t for t in g.tasks if keep_tasks is None or t in keep_tasks]
            ps = [p for p in g.policies if keep_policies is None or p in keep_policies]
            ss = [s for s in g.seeds if keep_seeds is None or s in keep_seeds]
            ds = [d for d in g.demo_seeds if keep_demos is None or d in keep_demos]
            if not (ts and ps and ss and ds):
                continue
            overrides = {**g.overrides, **(extra_overrides or {})}
            plan = make_plan(tasks=",".join(ts), policies=",".join(ps), seeds=",".join(map(str, ss)),
                             demo_seeds=",".join(map(str, ds)), profile=self.profile, out=Path(out) if out is not None else self.out,
                             overrides=overrides or None)
            out_plans.append((seed_major(plan), overrides))
        if not out_plans:
            raise MbabenchError(f"the filters leave no run of study {self.name!r}")
        return out_plans


def seed_major(plan: Plan) -> Plan:
    """The same runs, seed by seed: every task and policy of seed 0 first (the study's pilot, usable
    as soon as it is done), and the base and +MBA runs of a task and seed next to each other, so
    complete pairs accumulate while the study runs; within a seed, demo set by demo set. A plain sweep keeps
    (task, policy, demo seed, seed) order."""
    order = sorted(range(len(plan.runs)), key=lambda i: (plan.runs[i].seed, plan.runs[i].demo_seed, i))
    return dataclasses.replace(plan, runs=tuple(plan.runs[i] for i in order))


def _summary_runs(path: Path) -> list[tuple[RunKey, int, str]]:
    """(key, epochs, evaluation set) of every run in a summary.parquet; a file that is not one is a one-line error."""
    if not Path(path).is_file():
        raise MbabenchError(f"summary file not found: {path}")
    cols = ["task", "policy", "profile", "seed", "epochs", "eval_set"]
    df = read_parquet(path)
    df = df.assign(demo_seed=0) if "demo_seed" not in df.columns else df  # written before demo sets: set 0
    if missing := [c for c in cols if c not in df.columns]:
        raise MbabenchError(f"{path}: not a report summary (missing column(s) {', '.join(missing)})")
    try:
        return [(RunKey(str(r.task), str(r.policy), str(r.profile), int(r.seed), int(r.demo_seed)), int(r.epochs),
                 str(r.eval_set)) for r in df.itertuples()]
    except (TypeError, ValueError) as e:
        raise MbabenchError(f"{path}: a run row has a value of the wrong type ({e})") from None


def _check_schedule(path: Path, key: RunKey, epochs: int, evals: str, plan: Plan, overrides: dict) -> None:
    """A reused run must have trained for the grid's epochs and been scored on its evaluation episodes (the
    same episodes, cut at the same length)."""
    from mbabench.profiles import task_profile

    spec = next(t for t in plan.tasks if t.id == key.task)
    prof = task_profile(spec, key.profile, overrides or None)
    want_evals = eval_set_label(dataclasses.asdict(prof.eval))
    if epochs != prof.training.num_epochs or evals != want_evals:
        raise MbabenchError(f"{path}: run {key} was made with {epochs} epochs on evaluation set {evals!r}, the study's "
                            f"grid has {prof.training.num_epochs} epochs on {want_evals!r}; it cannot be reused")


def available() -> list[str]:
    names = set()
    for d in (Path.cwd() / STUDY_DIR, REPO_STUDIES):
        if d.is_dir():
            names |= {p.stem for p in d.glob("*.yaml")}
    return sorted(names)


def find_study(name: str) -> Path:
    """A study by name (studies/<name>.yaml under the working directory, then the repository's) or by path."""
    if name.endswith((".yaml", ".yml")) or "/" in name:
        path = Path(name)
        if not path.is_file():
            raise MbabenchError(f"study file not found: {path}")
        return path
    for d in (Path.cwd() / STUDY_DIR, REPO_STUDIES):
        if (d / f"{name}.yaml").is_file():
            return d / f"{name}.yaml"
    known = available()
    raise MbabenchError(f"unknown study {name!r}; known: {', '.join(known) if known else f'none (no {STUDY_DIR}/ folder)'}")


def _override_str(path: str, value) -> str:
    """A YAML value as the string `--set path=value` would give."""
    if isinstance(value, (list, tuple)):
        return ",".join(str(v) for v in value)
    if isinstance(value, dict):
        raise MbabenchError(f"override {path}: give dotted field names (e.g. {path}.field: value), not a mapping")
    return str(value)


def _overrides(raw, where: str) -> dict[str, str]:
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise MbabenchError(f"{where}: 'overrides' must be a mapping of FIELD: VALUE")
    return {str(k): _override_str(f"{where} {k}", v) for k, v in raw.items()}


def _str_list(raw, key: str, where: str) -> list[str]:
    if isinstance(raw, str):
        raw = [raw]
    if not isinstance(raw, list) or not raw or not all(isinstance(x, str) for x in raw):
        raise MbabenchError(f"{where}: '{key}' must be a non-empty list of names")
    return raw


def _reused_path(raw: str, study_file: Path) -> Path:
    """A `reuse` path as written (relative to the working directory, like `out`), else relative to the folder
    holding the study file's folder (the repository, for studies/), so a study loads from any directory."""
    for candidate in (Path(raw), study_file.resolve().parent.parent / raw):
        if candidate.is_file():
            return candidate
    raise MbabenchError(f"study file {study_file}: reused summary not found: {raw}")


def _seed_list(raw, key: str, where: str, top: int) -> list[int]:
    """A grid's `seeds` or `demo_seeds`, within what `train` takes (`top`; else every run would fail at its start)."""
    seeds = raw if isinstance(raw, list) else [raw]
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= top for s in seeds):
        raise MbabenchError(f"{where}: '{key}' must be a list of integers from 0 to {top}")
    return seeds


def _label(raw, where: str) -> str:
    if raw is None:
        return ""
    if not isinstance(raw, str) or not raw.strip():
        raise MbabenchError(f"{where}: 'label' must be a non-empty name (e.g. label: headroom)")
    return raw.strip()


def load_study(name: str) -> Study:
    """Read and check a study file; every problem is one line naming the file."""
    import yaml

    path = find_study(name)
    try:
        raw = load_yaml(path.read_text())
    except UnicodeDecodeError:
        raise MbabenchError(f"study file {path} is not text (UTF-8 YAML)") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise MbabenchError(f"study file {path} is not valid YAML{where}: {problem}") from None
    if not isinstance(raw, dict):
        raise MbabenchError(f"study file {path}: expected a mapping with keys {', '.join(sorted(_KEYS))}")
    unknown = set(raw) - _KEYS
    if unknown:
        raise MbabenchError(f"study file {path}: unknown key(s) {', '.join(sorted(map(str, unknown)))}; "
                            f"valid: {', '.join(sorted(_KEYS))}")
    missing = {"name", "profile", "grids"} - set(raw)
    if missing:
        raise MbabenchError(f"study file {path}: missing key(s) {', '.join(sorted(missing))}")
    if raw["name"] != path.stem:
        raise MbabenchError(f"study file {path}: name {raw['name']!r} differs from the file name {path.stem!r}")
    profile = str(raw["profile"])
    try:
        check_profile(profile)
    except MbabenchError as e:
        raise MbabenchError(f"study file {path}: {e}") from None
    base = _overrides(raw.get("overrides"), f"study file {path}")
    if not isinstance(raw["grids"], list) or not raw["grids"]:
        raise MbabenchError(f"study file {path}: 'grids' must be a non-empty list")
    grids = []
    for i, g in enumerate(raw["grids"]):
        where = f"study file {path}, grid {i + 1}"
        if not isinstance(g, dict):
            raise MbabenchError(f"{where}: expected a mapping with tasks, policies, seeds")
        bad = set(g) - _GRID_KEYS
        if bad or not {"tasks", "policies", "seeds"} <= set(g):
            raise MbabenchError(f"{where}: keys must be tasks, policies, seeds (and optionally demo_seeds, overrides, label); "
                                f"got {', '.join(sorted(map(str, g)))}")
        seeds = _seed_list(g["seeds"], "seeds", where, C.MAX_SEED)
        demo_seeds = _seed_list(g.get("demo_seeds", [0]), "demo_seeds", where, C.MAX_DEMO_SEED)
        try:  # unknown policies, tasks and overrides the profile cannot take fail here, before anything runs
            grid = Grid(tasks=tuple(_str_list(g["tasks"], "tasks", where)),
                        policies=tuple(parse_policies(",".join(_str_list(g["policies"], "policies", where)))),
                        seeds=tuple(dict.fromkeys(seeds)), overrides={**base, **_overrides(g.get("overrides"), where)},
                        label=_label(g.get("label"), where), demo_seeds=tuple(dict.fromkeys(demo_seeds)))
            make_plan(tasks=",".join(grid.tasks), policies=",".join(grid.policies), seeds="0", profile=profile,
                      overrides=grid.overrides or None)
        except MbabenchError as e:
            raise MbabenchError(str(e) if str(e).startswith(where) else f"{where}: {e}") from None
        grids.append(grid)
    reuse = raw.get("reuse") or []
    if isinstance(reuse, str):
        reuse = [reuse]
    if not isinstance(reuse, list) or not all(isinstance(x, str) and x for x in reuse):
        raise MbabenchError(f"study file {path}: 'reuse' must be a list of summary.parquet paths")
    if raw.get("out") and not isinstance(raw["out"], str):  # empty or absent: the default folder
        raise MbabenchError(f"study file {path}: 'out' must be a folder path, got {raw['out']!r}")
    study = Study(name=raw["name"], path=path, description=str(raw.get("description", "")).strip(), profile=profile,
                  out=Path(raw.get("out") or Path("results") / raw["name"]), grids=tuple(grids),
                  reuse=tuple(_reused_path(x, path) for x in reuse))
    return study
