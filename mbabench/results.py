"""The results schema: run identity, run-folder files, their columns, and Parquet/JSON I/O.

Trainer, evaluator, sweep and report all go through this module, so a column is named once.

A run is one (task, policy, profile, seed, demo seed). Its folder is named by that key, never a timestamp:
`<out>/<suite>/<task>/<policy>/<profile>/seed<k>/` on demo set 0 (the stores `generate-demos` makes by
default), `.../seed<k>-demo<d>/` on demo set d: the same depth either way, holding
  config.json          the resolved profile (every field), code and suite versions; for a plug-in policy
                       `plugin`: the package, version and reference it came from (docs/plugins.md)
  checkpoint.pt        latest training state (state dicts only; loaded with weights_only=True)
  train_log.parquet    one row per epoch: TRAIN_LOG_COLUMNS
  evals.parquet        one row per evaluation: EVAL_COLUMNS
  episodes.parquet     one row per evaluated episode: EPISODE_COLUMNS
  motion.parquet       MBA policies: one row per predicted chunk: MOTION_COLUMNS (mbabench.motion)
  videos/              rollout MP4s when eval.video_episodes > 0 or `mbabench eval --video`
  tensorboard/, wandb/ tracker mirrors of the Parquet logs (`--logger`); never read back
  result.json          RunResult, written once when the run is complete (its presence = done)
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import append_parquet, read_json, read_parquet, write_json

TRAIN_LOG_COLUMNS = {
    "epoch": "int64", "step": "int64", "loss": "float64", "loss_action": "float64",
    "loss_object": "float64", "lr": "float64", "epoch_time_s": "float64", "wall_time_s": "float64",
}
EVAL_COLUMNS = {
    "epoch": "int64", "step": "int64", "success_rate": "float64", "n_episodes": "int64",
    "mean_return": "float64", "top5_so_far": "float64", "eval_time_s": "float64", "protocol": "str",
    "val_action_mse": "float64",
    # MBA: mean error of the object head's predicted motion vs the object's actual poses (NaN otherwise)
    "motion_translation_error": "float64", "motion_rotation_error_deg": "float64",
}
EPISODE_COLUMNS = {
    "epoch": "int64", "episode": "int64", "seed": "int64", "success": "float64",
    "return": "float64", "steps": "int64",
}
# Columns a writer may leave out (NaN): they exist only for some policies, and older runs lack them.
OPTIONAL_COLUMNS = ("motion_translation_error", "motion_rotation_error_deg")
# Per chunk: the env step it was predicted at, the predicted and actual 9-d motion over its window
# (horizon x 9, flattened; actual = NaN after the episode's end) and the per-frame errors (m, deg).
MOTION_COLUMNS = {
    "epoch": "int64", "episode": "int64", "chunk": "int64", "step": "int64", "pred_motion": "list",
    "actual_motion": "list", "translation_error": "list", "rotation_error_deg": "list",
}


def seed_folder_name(seed: int, demo_seed: int = 0) -> str:
    """`seed2` on demo set 0 (every run made before demo sets were an axis keeps its folder), `seed2-demo1` else."""
    return f"seed{seed}" if demo_seed == 0 else f"seed{seed}-demo{demo_seed}"


@dataclasses.dataclass(frozen=True)
class RunKey:
    task: str  # "suite/name"
    policy: str
    profile: str
    seed: int  # the training seed
    demo_seed: int = 0  # the demo set trained on (`generate-demos --seed`)

    def __str__(self) -> str:
        return f"{self.task}/{self.policy}/{self.profile}/{seed_folder_name(self.seed, self.demo_seed)}"

    def folder(self, out: Path | str) -> Path:
        suite, name = self.task.split("/", 1)
        return Path(out) / suite / name / self.policy / self.profile / seed_folder_name(self.seed, self.demo_seed)


def run_dir(out: Path | str, task: str, policy: str, profile: str, seed: int, demo_seed: int = 0) -> Path:
    return RunKey(task, policy, profile, seed, demo_seed).folder(out)


@dataclasses.dataclass
class RunResult:
    """The one-line summary of a finished run (what the report aggregates)."""

    task: str
    policy: str
    profile: str
    seed: int
    top5_success: float  # DP3's metric: mean of the 5 best evaluation success rates (fewer if <5 evals)
    final_success: float  # success rate of the last evaluation (under `paper` epoch 2800: the last epoch is never evaluated)
    best_success: float
    best_epoch: int
    n_evals: int
    epochs: int
    wall_time_s: float
    code_version: str
    suite_version: int
    # what it computed on (devices.hardware_label), "; "-joined when its sittings differed; ""
    # in results written before it was recorded (shown as HARDWARE_NOT_RECORDED)
    hardware: str = ""
    demo_seed: int = 0  # the demo set (0 in results written before demo sets were recorded: they all used set 0)

    def write(self, folder: Path | str) -> None:
        write_json(Path(folder) / C.RUN_RESULT, dataclasses.asdict(self))

    @classmethod
    def read(cls, folder: Path | str) -> "RunResult":
        """The run's result.json, checked against the schema (field types, finite numbers) and
        against the folder it lives in (a run folder is named by its key): a bad file is an error naming it."""
        path = Path(folder) / C.RUN_RESULT
        raw = read_json(path)
        if not isinstance(raw, dict):
            raise MbabenchError(f"{path}: not a run result (a JSON {type(raw).__name__}, not an object)")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        missing = {n for n, f in fields.items() if f.default is dataclasses.MISSING} - set(raw)
        if missing:
            raise MbabenchError(f"{path}: missing field(s) {', '.join(sorted(missing))}")
        for name, f in fields.items():
            if name in raw and not _has_type(raw[name], f.type):
                raise MbabenchError(f"{path}: field {name} is {raw[name]!r}, expected {f.type}")
            if f.type == "float" and name in raw and not math.isfinite(raw[name]):
                raise MbabenchError(f"{path}: field {name} is {raw[name]!r}, expected a finite number")
        result = cls(**{k: raw[k] for k in fields if k in raw})
        result._check_folder(Path(folder), path)
        return result

    def _check_folder(self, folder: Path, path: Path) -> None:
        """A known task and policy, and the run folder's own: a result.json copied into another run's
        folder would be reported as that run."""
        from mbabench.tasks import all_tasks

        # Plug-in policies are registered above this module, so a policy is checked by its form only; the
        # folder check below ties it to the folder it sits in.
        if self.task not in {t.id for t in all_tasks()} or not POLICY_NAME.fullmatch(self.policy):
            raise MbabenchError(f"{path}: task {self.task!r} / policy {self.policy!r} is not one of the benchmark's "
                                "(`mbabench tasks` lists the tasks, `mbabench policies` the policies)")
        key = RunKey(self.task, self.policy, self.profile, self.seed, self.demo_seed)
        expected = key.folder("").parts
        if folder.name.startswith("seed") and folder.parts[-len(expected):] != expected:
            raise MbabenchError(f"{path}: holds the result of {key}, not of the run folder it is in")


_JSON_TYPES = {"str": (str,), "int": (int,), "float": (int, float)}
POLICY_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # a built-in's or a registered plug-in's name


def _has_type(value, annotation: str) -> bool:
    """A JSON value against a field annotation of RunResult (`str`, `int`, `float`; bools are not numbers)."""
    return isinstance(value, _JSON_TYPES[annotation]) and not isinstance(value, bool)


HARDWARE_NOT_RECORDED = "not recorded"  # a run's (or a sitting's) hardware from before it was recorded


def eval_set_label(ev: dict) -> str:
    """Which evaluation episodes a run is scored on, from its profile's `eval` section: "mbabench:100000+20"
    (protocol, first reset seed, episodes; DP3's protocol is unseeded: "dp3:unseeded+20"), with
    " max_steps=N" when episodes are cut short. Paired runs and reused runs must share it."""
    start = "unseeded" if ev["protocol"] == "dp3" else ev["seed_base"]
    return f"{ev['protocol']}:{start}+{ev['episodes']}" + (f" max_steps={ev['max_steps']}" if ev.get("max_steps") else "")


def is_done(folder: Path | str) -> bool:
    return (Path(folder) / C.RUN_RESULT).exists()


def top_k_mean(rates, k: int = 5) -> float:
    """Mean of the k largest values (all of them if fewer): DP3's `SR_test_L5` at the end of a run."""
    values = sorted((float(r) for r in rates), reverse=True)[:k]
    if not values:
        raise MbabenchError("top-k of an empty list of success rates")
    return float(np.mean(values))


def running_top_k(rates, k: int = 5) -> list[float]:
    """DP3's LargestKRecorder logged after each evaluation: top-k mean of the rates seen so far."""
    return [top_k_mean(rates[: i + 1], k) for i in range(len(rates))]


def _coerce(rows: list[dict], columns: dict[str, str], what: str) -> list[dict]:
    out = []
    for r in rows:
        r = {c: float("nan") for c in OPTIONAL_COLUMNS if c in columns and c not in r} | r
        extra = set(r) - set(columns)
        missing = set(columns) - set(r)
        if extra or missing:
            raise MbabenchError(f"{what} row has wrong columns (extra {sorted(extra)}, missing {sorted(missing)})")
        out.append(r)
    return out


def append_train_log(folder: Path | str, rows: list[dict]) -> None:
    append_parquet(Path(folder) / C.RUN_TRAIN_LOG, _coerce(rows, TRAIN_LOG_COLUMNS, "train log"))


def append_evals(folder: Path | str, rows: list[dict]) -> None:
    append_parquet(Path(folder) / C.RUN_EVALS, _coerce(rows, EVAL_COLUMNS, "eval"))


def append_episodes(folder: Path | str, rows: list[dict]) -> None:
    append_parquet(Path(folder) / C.RUN_EPISODES, _coerce(rows, EPISODE_COLUMNS, "episode"))


def append_motion(folder: Path | str, rows: list[dict]) -> None:
    if rows:
        append_parquet(Path(folder) / C.RUN_MOTION, _coerce(rows, MOTION_COLUMNS, "motion"))


def read_table(folder: Path | str, name: str):
    """Read one of the run's Parquet logs (empty DataFrame with the right columns if absent)."""
    import pandas as pd

    columns = {C.RUN_TRAIN_LOG: TRAIN_LOG_COLUMNS, C.RUN_EVALS: EVAL_COLUMNS, C.RUN_EPISODES: EPISODE_COLUMNS,
               C.RUN_MOTION: MOTION_COLUMNS}[name]
    path = Path(folder) / name
    empty = pd.DataFrame({c: pd.Series(dtype=t if t not in ("str", "list") else "object") for c, t in columns.items()})
    if not path.exists():
        return empty
    if not path.is_file():
        raise MbabenchError(f"{path}: a folder, not a Parquet file")
    df = read_parquet(path)
    if len(df) == 0:  # a log appended with no rows has no columns either
        return empty
    check_columns(df, columns, path)
    return df


def check_columns(df, columns: dict[str, str], path: Path | str) -> None:
    """Refuse a table that lacks a column of `columns` (OPTIONAL_COLUMNS aside) or holds one of the wrong
    kind (text where numbers belong, ...), naming the file and the column."""
    import pandas as pd

    missing = [c for c in columns if c not in df.columns and c not in OPTIONAL_COLUMNS]
    if missing:
        raise MbabenchError(f"{path}: missing column(s) {', '.join(missing)}")
    for c, kind in columns.items():
        if c not in df.columns or df[c].isna().all():
            continue
        ok = {"int64": pd.api.types.is_integer_dtype, "float64": pd.api.types.is_numeric_dtype,
              "str": lambda s: s.dropna().map(lambda v: isinstance(v, str)).all(),
              "list": lambda s: s.dropna().map(lambda v: hasattr(v, "__len__") and not isinstance(v, str)).all()}[kind]
        if not ok(df[c]) or (kind != "str" and pd.api.types.is_bool_dtype(df[c])):
            raise MbabenchError(f"{path}: column {c} holds {df[c].dtype} values, expected {kind}")


def code_version() -> str:
    """Package version plus the git commit when run from a checkout (every results row carries it),
    with `.dirty` when tracked files of the package or the task registry at the checkout's root (which
    sets episode lengths, point counts and success rules) differ from that commit: such a result cannot
    be re-made from it."""
    import subprocess

    from mbabench import __version__

    here = Path(__file__).parent
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here,
                             capture_output=True, text=True, timeout=5).stdout.strip()
        if sha and subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", "../tasks.yaml"],
                                  cwd=here, capture_output=True, text=True, timeout=10).stdout.strip():
            sha += ".dirty"
    except Exception:
        sha = ""
    return f"{__version__}+{sha}" if sha else __version__


def run_code_version(folder: Path | str) -> str:
    """The code a run was trained with, for its result.json: the version recorded in config.json when
    the run started, and `<start>..<now>` when it was resumed under other code (a study must be able
    to tell a run that straddled a code change)."""
    now = code_version()
    try:
        started = read_json(Path(folder) / C.RUN_CONFIG).get("code_version", now)
    except (OSError, ValueError, MbabenchError):
        return now
    return started if started == now else f"{started}..{now.split('+', 1)[-1]}"
