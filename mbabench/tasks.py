"""The task registry: `tasks.yaml` turned into frozen, validated `TaskSpec`s.

Every other module asks this one for task facts; per-task numbers never live in code.
"""

from __future__ import annotations

import dataclasses
import os
from functools import lru_cache
from pathlib import Path

import yaml

from mbabench.errors import MbabenchError
from mbabench.io import load_yaml

SUITES = ("metaworld", "adroit", "dexart")
GROUPS = ("adroit", "dexart", "easy", "medium", "hard", "very_hard")
EXPERTS = ("scripted", "vrl3", "ppo", "dexart_scripted", "adroit_scripted")
SUCCESS_RULES = ("any_step", "end_of_episode")
# Rules only DP3's runners use (`success_dp3`, under `protocol="dp3"`); scored in `mbabench.evaluate.SCORING`.
DP3_SUCCESS_RULES = SUCCESS_RULES + ("mean_of_last_two",)
POINT_CLOUD_NORMS = ("limits", "identity")
# Training options a task may set (DP3's task yamls differ only in these); the trainer applies them
# over the profile and under the user's --set. Each maps to a `training.<name>` profile field.
TRAINING_OPTIONS = {"max_train_episodes": "a positive integer: training demos kept after the held-out split (DP3)"}


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One benchmark task, after merging its suite defaults."""

    id: str  # "suite/name", e.g. "metaworld/hammer"
    suite: str
    group: str  # easy / medium / hard / very_hard for MetaWorld; the suite name otherwise
    env_id: str  # the simulator's own id (MetaWorld "hammer-v3", "AdroitHandDoor-v1", ...)
    expert: str  # scripted | vrl3 | ppo
    num_demos: int
    episode_length: int  # policy-visible env steps per episode (after action repeat)
    action_repeat: int
    action_dim: int
    agent_pos_dim: int
    camera: str
    image_size: int
    depth_size: int
    num_points: int
    crop_min: tuple[float, float, float]
    crop_max: tuple[float, float, float]
    success: str  # any_step | end_of_episode
    object: str  # body (MuJoCo) or link (SAPIEN) whose pose MBA predicts
    object_note: str
    eval_max_steps: int | None = None  # evaluation cap when shorter than episode_length (DexArt: 50)
    fallback_expert: str | None = None  # the expert used when `expert` is learned and has no checkpoint
    success_dp3: str | None = None  # the rule under protocol dp3 where DP3's runner differs (Adroit)
    point_cloud_norm: str = "limits"  # DP3's point-cloud normalizer: limits (MetaWorld, Adroit) | identity (DexArt)
    imagined_points: bool = False  # DexArt: policies append the 96 imagined hand points to the cloud
    training: tuple[tuple[str, int], ...] = ()  # per-task training options over the profile's (see TRAINING_OPTIONS)

    @property
    def training_overrides(self) -> dict[str, int]:
        """The task's training options as profile overrides (`training.max_train_episodes` -> 90)."""
        return {f"training.{k}": v for k, v in self.training}

    @property
    def name(self) -> str:
        return self.id.split("/", 1)[1]

    @property
    def eval_steps(self) -> int:
        return self.eval_max_steps or self.episode_length


_FIELDS = {f.name: f for f in dataclasses.fields(TaskSpec)}
_REQUIRED = {n for n, f in _FIELDS.items() if f.default is dataclasses.MISSING}


def registry_path() -> Path:
    """`$MBABENCH_TASKS`, else the repository's `tasks.yaml`, else the copy shipped in the package."""
    env = os.environ.get("MBABENCH_TASKS")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[1] / "tasks.yaml"
    return repo if repo.exists() else Path(__file__).resolve().parent / "data" / "tasks.yaml"


def yaml_error_text(e: Exception) -> str:
    """A YAML parse error in one line, with the line and column where the parser stopped."""
    mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
    what = " ".join(filter(None, [getattr(e, "context", None), getattr(e, "problem", None)])) or str(e).splitlines()[0]
    return f"line {mark.line + 1}, column {mark.column + 1}: {what}" if mark is not None else what


def _build(row: dict, defaults: dict, where: str) -> TaskSpec:
    if not isinstance(row, dict) or "id" not in row:
        raise MbabenchError(f"{where}: each task needs an 'id'")
    tid = row["id"]
    if not isinstance(tid, str) or tid.count("/") != 1:
        raise MbabenchError(f"{where} ({tid!r}): id must look like 'suite/name'")
    suite = tid.split("/")[0]
    if suite not in SUITES:
        raise MbabenchError(f"{where} ({tid}): unknown suite {suite!r}; expected one of {', '.join(SUITES)}")
    merged = {**defaults.get(suite, {}), **row, "suite": suite}
    unknown = set(merged) - set(_FIELDS)
    if unknown:
        raise MbabenchError(f"task {tid}: unknown field(s) {', '.join(sorted(unknown))}")
    missing = _REQUIRED - set(merged)
    if missing:
        raise MbabenchError(f"task {tid}: missing field(s) {', '.join(sorted(missing))}")
    for key in ("crop_min", "crop_max"):
        v = merged[key]
        if not (isinstance(v, (list, tuple)) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v)):
            raise MbabenchError(f"task {tid}: {key} must be a list of 3 numbers, got {v!r}")
        merged[key] = tuple(float(x) for x in v)
    merged["training"] = _training_options(tid, merged.get("training", ()))
    if merged.get("point_cloud_norm", "limits") not in POINT_CLOUD_NORMS:
        raise MbabenchError(f"task {tid}: point_cloud_norm {merged['point_cloud_norm']!r} is not one of {', '.join(POINT_CLOUD_NORMS)}")
    if not isinstance(merged.get("imagined_points", False), bool):
        raise MbabenchError(f"task {tid}: imagined_points must be true or false, got {merged['imagined_points']!r}")
    for key in ("num_demos", "episode_length", "action_repeat", "action_dim", "agent_pos_dim",
                "image_size", "depth_size", "num_points"):
        if not isinstance(merged[key], int) or merged[key] <= 0:
            raise MbabenchError(f"task {tid}: {key} must be a positive integer, got {merged[key]!r}")
    checks = (("group", GROUPS), ("expert", EXPERTS), ("success", SUCCESS_RULES), ("success_dp3", DP3_SUCCESS_RULES),
              ("fallback_expert", EXPERTS))
    for key, allowed in checks:
        if key in merged and merged[key] not in allowed:
            raise MbabenchError(f"task {tid}: {key} {merged[key]!r} is not one of {', '.join(allowed)}")
    if suite != "metaworld" and merged["group"] != suite:
        raise MbabenchError(f"task {tid}: group must be {suite!r} for the {suite} suite")
    if suite == "metaworld" and merged["group"] in ("adroit", "dexart"):
        raise MbabenchError(f"task {tid}: MetaWorld tasks need group easy, medium, hard or very_hard")
    return TaskSpec(**merged)


def _training_options(tid: str, raw) -> tuple[tuple[str, int], ...]:
    """A task's `training:` mapping, checked against TRAINING_OPTIONS, as sorted (name, value) pairs."""
    if raw in ((), None):
        return ()
    if not isinstance(raw, dict):
        raise MbabenchError(f"task {tid}: training must be a mapping of options, got {raw!r}")
    for name, value in raw.items():
        if name not in TRAINING_OPTIONS:
            raise MbabenchError(f"task {tid}: unknown training option {name!r} (known: {', '.join(TRAINING_OPTIONS)})")
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise MbabenchError(f"task {tid}: training.{name} must be {TRAINING_OPTIONS[name]}, got {value!r}")
    return tuple(sorted(raw.items()))


def load_registry(path: Path | str | None = None) -> dict[str, TaskSpec]:
    """Parse and validate the registry; the error names the bad entry."""
    path = Path(path) if path else registry_path()
    try:
        doc = load_yaml(path.read_text())
    except FileNotFoundError:
        raise MbabenchError(f"task registry not found: {path}") from None
    except yaml.YAMLError as e:
        raise MbabenchError(f"{path}: not valid YAML ({yaml_error_text(e)})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("tasks"), list):
        raise MbabenchError(f"{path}: expected a mapping with a 'tasks' list")
    defaults = doc.get("suites") or {}
    tasks: dict[str, TaskSpec] = {}
    for i, row in enumerate(doc["tasks"]):
        spec = _build(row, defaults, f"{path.name} entry {i}")
        if spec.id in tasks:
            raise MbabenchError(f"task {spec.id}: listed twice in {path.name}")
        tasks[spec.id] = spec
    return tasks


@lru_cache(maxsize=None)
def _cached_registry() -> dict[str, TaskSpec]:
    return load_registry()


def all_tasks() -> list[TaskSpec]:
    return list(_cached_registry().values())


def get_task(task_id: str) -> TaskSpec:
    """Look a task up by id; the bare name works when it is unique (`drawer-open`, not `hammer`)."""
    reg = _cached_registry()
    if task_id in reg:
        return reg[task_id]
    matches = [t for t in reg.values() if t.name == task_id]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise MbabenchError(f"task name {task_id!r} is ambiguous: use one of {', '.join(t.id for t in matches)}")
    raise MbabenchError(f"unknown task {task_id!r}; run `mbabench tasks` for the {len(reg)} valid ids")


def split_commas(value: str | None) -> list[str]:
    """A CLI list (`a, b,,c`) -> ["a", "b", "c"]; every comma-separated filter of the CLI reads it so.

    None (the option not given) is []; a given list with no name in it (`--suite ,`, `--policies ""`) is
    an error, never "everything" (a stray comma must not plan 684 runs)."""
    if value is None:
        return []
    names = [v.strip() for v in value.split(",") if v.strip()]
    if not names:
        raise MbabenchError(f"empty list {value!r}: give at least one name")
    return names


def select_tasks(suite: str | None = None, group: str | None = None, tasks: str | None = None) -> list[TaskSpec]:
    """The CLI's task filter: `--suite metaworld|adroit|dexart|all`, `--group easy,hard`, `--tasks a,b`."""
    suites = split_commas(suite)
    for s in suites:
        if s != "all" and s not in SUITES:
            raise MbabenchError(f"unknown suite {s!r}; valid: {', '.join(SUITES)}, all")
    groups = split_commas(group)
    for g in groups:
        if g not in GROUPS:
            raise MbabenchError(f"unknown group {g!r}; valid: {', '.join(GROUPS)}")
    chosen = [get_task(t) for t in dict.fromkeys(split_commas(tasks))] if tasks is not None else all_tasks()
    if suites and "all" not in suites:
        chosen = [t for t in chosen if t.suite in suites]
    if groups:
        chosen = [t for t in chosen if t.group in groups]
    if not chosen:
        raise MbabenchError("no task matches the given --suite/--group/--tasks filters")
    return chosen
