"""Run folders -> the summary (one row per run) and the aggregate (per task and per group x policy).

  per run      top-5 = mean of the 5 best evaluation success rates (DP3's final `SR_test_L5`,
               docs/protocol.md#top-5), final = the last evaluation, best epoch = the first epoch reaching the max;
  per task     mean and std over seeds, n seeds, a 95% t-interval and a 95% percentile-bootstrap interval
               over seeds (boot95_*; every resample enumerated for n ≤ 6 seeds, see stats.bootstrap_ci);
  per group    mean over the group's tasks of the per-task means (docs/protocol.md#the-papers-numbers derives the paper's
               Table 1 this way, and so does "Average (57)": a mean over all 57 tasks, not over groups);
               ± is the mean over tasks of the per-task std, the convention that reproduces the paper's
               Table 1 from its per-task numbers; the group's 95% CI is a t-interval over seeds of the
               per-seed group means (seed k's group score = mean over tasks of seed k's top-5), and the
               bootstrap interval over the same per-seed group means.
Std over seeds is the sample std (ddof=1); DP3 and the paper do not say which (docs/protocol.md#open-choices).
With runs on several demo sets (`demo_seed`) a task's replicates are its (training seed, demo set) runs, so
its std spans both; docs/uncertainty.md says which sources each ± holds.
"""

from __future__ import annotations

import importlib.resources
import math
from pathlib import Path

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import read_parquet
from mbabench.report.stats import bootstrap_ci, mean_std_ci
from mbabench.results import HARDWARE_NOT_RECORDED, RunResult, check_columns, eval_set_label, read_table, top_k_mean
from mbabench.tasks import all_tasks

METHODS = {"dp3": "DP3", "dp3_mba": "DP3+MBA", "dp": "DP", "dp_mba": "DP+MBA"}  # the paper's column order
PAIRS = (("dp3", "dp3_mba"), ("dp", "dp_mba"))  # base, +MBA: the better one is set in bold


def method_name(policy: str) -> str:
    """A policy's label: the paper's for the built-ins, `<name>+MBA` for a plug-in's variant, else its id."""
    if policy in METHODS:
        return METHODS[policy]
    if policy.endswith(C.MBA_SUFFIX):
        return method_name(policy[: -len(C.MBA_SUFFIX)]) + "+MBA"
    return policy


def policy_order(policies) -> list[str]:
    """The built-ins in the paper's order, then any other policy, each base followed by its +MBA variant."""
    present = set(policies)
    others = sorted(present - set(METHODS), key=lambda p: (p.removesuffix(C.MBA_SUFFIX), p.endswith(C.MBA_SUFFIX)))
    return [p for p in METHODS if p in present] + others
GROUPS = {"adroit": "Adroit", "dexart": "DexArt", "easy": "MetaWorld Easy", "medium": "MetaWorld Medium",
          "hard": "MetaWorld Hard", "very_hard": "MetaWorld Very Hard"}
ALL = "all"  # the "Average (57)" column
SHOWCASE = ("adroit/door", "adroit/pen", "dexart/laptop", "dexart/toilet", "metaworld/bin-picking",
            "metaworld/box-close", "metaworld/hammer", "metaworld/peg-insert-side", "metaworld/disassemble",
            "metaworld/shelf-place", "metaworld/reach")  # the paper's Table 2, in its order
SUITE_NAMES = {"adroit": "Adroit", "dexart": "DexArt", "metaworld": "MetaWorld"}
SUMMARY_COLUMNS = ("task", "suite", "group", "policy", "profile", "seed", "demo_seed", "top5_pct", "final_pct", "trained_mean_pct", "best_pct",
                   "best_epoch", "n_evals", "epochs", "wall_time_s", "code_version", "suite_version", "eval_set",
                   "motion_translation_cm", "motion_rotation_deg", "protocol", "eval_epochs", "eval_success_pct", "hardware",
                   "policy_source")
_TEXT = ("task", "suite", "group", "policy", "profile", "code_version", "eval_set", "protocol", "hardware", "policy_source")
_INTEGER = ("seed", "best_epoch", "n_evals", "epochs", "suite_version")
SUMMARY_TYPES = {c: "str" if c in _TEXT else "int64" if c in _INTEGER else "list" if c.startswith("eval_") else "float64"
                 for c in SUMMARY_COLUMNS}  # what a --from-summary file is checked against
# trained_mean_pct: mean success over the evaluations after epoch 0 (the untrained policy's score left out):
# a less noisy metric than top-5 when a run has few evaluations (the paired statistics' sensitivity check).
# eval_*: the run's learning curve (every evaluation's epoch and success %), for the per-run table.
# hardware: what the run computed on (RunResult.hardware; "" when not recorded), for the compute table.
# policy_source: a plug-in's package, version and reference ("my-pkg 0.1.0 (my_pkg.policy:POLICY)", from
# config.json); "" for a built-in policy and in summaries written before it was recorded.
# demo_seed: the demo set the run trained on (generate-demos --seed; 0 in summaries written before it was recorded).
# motion_*: MBA runs, the final evaluation's mean error of the predicted object motion (mbabench.motion); NaN otherwise
TOP_K = 5  # a run with fewer evaluations has a top-5 of fewer values: the tables mark it



# ---------------------------------------------------------------- loading
def paper_results():
    """The paper's per-task numbers (percent), shipped with the package: task id, policy, mean, std."""
    import pandas as pd

    with importlib.resources.files("mbabench").joinpath("data/sim_results.csv").open() as f:
        raw = pd.read_csv(f)
    return pd.DataFrame({"task": raw["suite"] + "/" + raw["task"], "group": raw["group"], "policy": raw["method"],
                         "mean": raw["mean"].astype(float), "std": raw["std"].astype(float)})


def summarize_run(folder: Path) -> dict:
    """One summary row from a finished run folder; metrics recomputed from its evaluation rows."""
    result = RunResult.read(folder)
    evals = read_table(folder, C.RUN_EVALS)
    if len(evals):
        evals = evals.sort_values("epoch", kind="stable")
        rates = evals["success_rate"].to_numpy(dtype=float)
        if not ((rates >= 0) & (rates <= 1)).all():  # NaN fails too
            raise MbabenchError(f"{Path(folder) / C.RUN_EVALS}: success_rate holds {rates[~((rates >= 0) & (rates <= 1))][0]}, "
                                "expected success rates in [0, 1]")
        top5, final = top_k_mean(rates, 5), float(rates[-1])
        best_i = int(np.argmax(rates))  # first occurrence of the max
        best, best_epoch, n_evals = float(rates[best_i]), int(evals["epoch"].iloc[best_i]), len(rates)
        last = evals.iloc[-1]
        motion_cm = 100 * float(last.get("motion_translation_error", np.nan))
        motion_deg = float(last.get("motion_rotation_error_deg", np.nan))
        curve_epochs, curve_pct = [int(e) for e in evals["epoch"]], [100 * float(r) for r in rates]
        trained = [p for e, p in zip(curve_epochs, curve_pct) if e > 0]
        trained_mean = float(np.mean(trained)) if trained else float("nan")
    else:  # a run without its log (copied result.json only): trust the result file
        top5, final, best = result.top5_success, result.final_success, result.best_success
        best_epoch, n_evals = result.best_epoch, result.n_evals
        motion_cm = motion_deg = float("nan")
        curve_epochs, curve_pct, trained_mean = [], [], float("nan")
    suite = result.task.split("/")[0]
    group = _task_groups().get(result.task, suite)
    protocol = _run_protocol(folder, evals)
    return dict(task=result.task, suite=suite, group=group, policy=result.policy, profile=result.profile,
                seed=int(result.seed), demo_seed=int(result.demo_seed), top5_pct=100 * top5, final_pct=100 * final, trained_mean_pct=trained_mean,
                best_pct=100 * best,
                best_epoch=best_epoch, n_evals=n_evals, epochs=int(result.epochs),
                wall_time_s=float(result.wall_time_s), code_version=result.code_version,
                suite_version=int(result.suite_version), eval_set=eval_set(folder),
                motion_translation_cm=motion_cm, motion_rotation_deg=motion_deg, protocol=protocol,
                eval_epochs=curve_epochs, eval_success_pct=curve_pct, hardware=result.hardware,
                policy_source=policy_source(folder))


def policy_source(folder: Path) -> str:
    """Which plug-in made a run (its config.json's record): the package, version and reference; "" for a built-in."""
    from mbabench.io import read_json

    path = Path(folder) / C.RUN_CONFIG
    try:
        config = read_json(path) if path.exists() else {}
    except MbabenchError:  # a damaged config.json costs the run this column, as it does eval_set, not the report
        return ""
    origin = config.get(C.RUN_PLUGIN) if isinstance(config, dict) else None
    if not isinstance(origin, dict):
        return ""
    return f"{origin.get('package', '?')} {origin.get('version', '?')} ({origin.get('reference', '?')})"


def eval_set(folder: Path) -> str:
    """A run's `results.eval_set_label`, from its config.json; "" without one."""
    from mbabench.io import read_json

    path = Path(folder) / C.RUN_CONFIG
    if not path.exists():
        return ""
    try:
        return eval_set_label(read_json(path)["profile"]["eval"])
    except (KeyError, TypeError, MbabenchError):
        return ""


def _run_protocol(folder: Path, evals) -> str:
    """The evaluation protocol of a run's numbers: its evaluation rows', else its profile's."""
    if len(evals) and "protocol" in evals:
        return ",".join(sorted(set(map(str, evals["protocol"].dropna())))) or "unknown"
    try:
        from mbabench.io import read_json

        return str(read_json(Path(folder) / C.RUN_CONFIG)["profile"]["eval"]["protocol"])
    except (MbabenchError, KeyError, TypeError):
        return "unknown"


def _task_groups() -> dict[str, str]:
    return {t.id: t.group for t in all_tasks()}


def run_folders(results: Path) -> list[Path]:
    return sorted(p.parent for p in Path(results).rglob(C.RUN_RESULT))


def summarize(results: Path | str, profile: str | None = None):
    """summary DataFrame: one row per finished (task, policy, profile, seed) under `results`."""
    import pandas as pd

    results = Path(results)
    if not results.is_dir():
        raise MbabenchError(f"results folder not found: {results}")
    folders = run_folders(results)
    rows = [summarize_run(f) for f in folders]
    if not rows:
        raise MbabenchError(f"no finished run (result.json) under {results}")
    first: dict[tuple, Path] = {}
    for folder, r in zip(folders, rows):  # e.g. --results results/ over two studies that share a run's key
        key = (r["task"], r["policy"], r["profile"], int(r["seed"]), int(r["demo_seed"]))
        if key in first:
            raise MbabenchError(f"the run {' '.join(map(str, key[:3]))} seed {key[3]} (demo set {key[4]}) is under "
                                f"{results} twice: {first[key]} and {folder}; give --results one of their folders")
        first[key] = folder
    return _one_profile(pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS)), profile, results)


def read_summary(path: Path | str, profile: str | None = None):
    """A summary.parquet written by `summarize` (e.g. the one committed in results/), read back as the
    summary of its runs: every table, statistic and figure can be re-made from it without the run folders."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise MbabenchError(f"summary file not found: {path}")
    df = read_parquet(path)
    for col in ("hardware", "policy_source"):  # summaries written before they were recorded
        if col not in df.columns:
            df = df.assign(**{col: ""})
    if "demo_seed" not in df.columns:  # written before demo sets were an axis: every run trained on set 0
        df = df.assign(demo_seed=0)
    missing = [c for c in SUMMARY_COLUMNS if c not in df.columns]
    if missing:
        raise MbabenchError(f"{path}: not a report summary (missing column(s) {', '.join(missing)})")
    if df.empty:
        raise MbabenchError(f"{path}: no runs in it")
    check_columns(df, SUMMARY_TYPES, path)
    for c in ("top5_pct", "final_pct", "best_pct", "wall_time_s"):
        if not np.isfinite(df[c].to_numpy(dtype=float)).all():
            raise MbabenchError(f"{path}: column {c} holds a non-finite value")
    _check_summary_runs(df, path)
    df = pd.DataFrame(df, columns=list(SUMMARY_COLUMNS))
    for col in ("eval_epochs", "eval_success_pct"):  # Parquet gives arrays back; the summary holds lists
        df[col] = df[col].map(list)
    return _one_profile(df, profile, path)


def _check_summary_runs(df, path: Path) -> None:
    """The rules a run folder's result.json meets, for a summary's rows: a benchmark task, a policy name,
    and each run once (a row twice would count one run as two seeds)."""
    from mbabench.results import POLICY_NAME
    from mbabench.tasks import all_tasks

    unknown = sorted(set(df["task"]) - {t.id for t in all_tasks()})
    if unknown:
        raise MbabenchError(f"{path}: task {unknown[0]!r} is not one of the benchmark's (`mbabench tasks` lists them)")
    bad = sorted(p for p in set(df["policy"]) if not POLICY_NAME.fullmatch(str(p)))
    if bad:
        raise MbabenchError(f"{path}: {bad[0]!r} is not a policy name")
    key = ["task", "policy", "profile", "seed", "demo_seed"]
    twice = df[df.duplicated(key)]
    if len(twice):
        row = twice.iloc[0]
        raise MbabenchError(f"{path}: the run {row['task']} {row['policy']} {row['profile']} seed {row['seed']} "
                            f"(demo set {row['demo_seed']}) is in it more than once")


def merge_summaries(results: Path | str, extra: list | tuple = (), profile: str | None = None, only=None):
    """The summary of the run folders under `results` plus the rows of `extra` summary files for runs that have
    no finished folder there (the first file that holds a run wins), keeping of theirs only the runs whose
    (task, policy, profile, seed, demo_seed) is in `only` (a study's runs; None keeps all). With no extra file,
    `summarize`."""
    import pandas as pd

    if not extra:
        return summarize(results, profile)
    results = Path(results)
    folders = [summarize_run(f) for f in run_folders(results)] if results.is_dir() else []
    frames = [pd.DataFrame(folders, columns=list(SUMMARY_COLUMNS))]
    seen = {(r["task"], r["policy"], r["profile"], int(r["seed"]), int(r["demo_seed"])) for r in folders}
    for path in extra:
        rows = read_summary(path)
        keys = list(zip(rows["task"], rows["policy"], rows["profile"], rows["seed"].astype(int), rows["demo_seed"].astype(int)))
        new = [k not in seen and (only is None or k in only) for k in keys]
        frames.append(rows[new])
        seen.update(keys)
    df = pd.concat([f for f in frames if len(f)], ignore_index=True)
    if df.empty:
        raise MbabenchError(f"no finished run under {results} nor in {', '.join(map(str, extra))}")
    return _one_profile(df, profile, results)


def _one_profile(df, profile: str | None, where: Path):
    """The summary of one profile, sorted: a report never mixes profiles (they train different budgets)."""
    profiles = sorted(df["profile"].unique())
    if profile is not None:
        df = df[df["profile"] == profile]
        if df.empty:
            raise MbabenchError(f"no finished '{profile}' run in {where}; found profile(s) {', '.join(profiles)}")
    elif len(profiles) > 1:
        raise MbabenchError(f"{where} holds runs of several profiles ({', '.join(profiles)}): pick one with --profile")
    return df.sort_values(["task", "policy", "demo_seed", "seed"]).reset_index(drop=True)


def with_demo_seed(summary):
    """The summary with its `demo_seed` column (0, demo set 0, in a frame made without one)."""
    return summary if "demo_seed" in summary else summary.assign(demo_seed=0)


def group_members(group: str) -> list[str]:
    tasks = all_tasks()
    return [t.id for t in tasks] if group == ALL else [t.id for t in tasks if t.group == group]


AGGREGATE_COLUMNS = ("level", "key", "policy", "mean", "std", "n_seeds", "n_seeds_expected", "ci95_low",
                     "ci95_high", "n_tasks", "n_tasks_expected", "boot95_low", "boot95_high", "min_evals")


def aggregate(summary):
    """Per task x policy and per group x policy statistics of the top-5 success (see the module docstring)."""
    import pandas as pd

    summary = with_demo_seed(summary)
    # a replicate is a (training seed, demo set); with one demo set, as the paper, a training seed
    expected_seeds = sorted(set(zip(summary["seed"], summary["demo_seed"])))
    rows = []
    per_task = {}
    min_evals = {}  # fewest evaluations of any run behind a number (< TOP_K: a top-5 of fewer values)
    for (task, policy), g in summary.groupby(["task", "policy"], sort=True):
        mean, std, n, lo, hi = mean_std_ci(g["top5_pct"])
        blo, bhi = bootstrap_ci(g["top5_pct"])
        per_task[task, policy] = (mean, std, dict(zip(zip(g["seed"], g["demo_seed"]), g["top5_pct"])))
        min_evals[task, policy] = int(g["n_evals"].min())
        rows.append(dict(level="task", key=task, policy=policy, mean=mean, std=std, n_seeds=n,
                         n_seeds_expected=len(expected_seeds), ci95_low=lo, ci95_high=hi, n_tasks=1, n_tasks_expected=1,
                         boot95_low=blo, boot95_high=bhi, min_evals=min_evals[task, policy]))
    for group in (*GROUPS, ALL):
        members = group_members(group)
        for policy in policy_order(summary["policy"]):
            have = [per_task[t, policy] for t in members if (t, policy) in per_task]
            if not have:
                continue
            means = [m for m, _, _ in have]
            stds = [s for _, s, _ in have if not math.isnan(s)]
            # The CI treats seeds as replicates: only seeds every present task has count.
            common = set.intersection(*(set(d) for _, _, d in have))
            seed_means = [np.mean([d[s] for _, _, d in have]) for s in sorted(common)]
            _, _, _, lo, hi = mean_std_ci(seed_means)
            blo, bhi = bootstrap_ci(seed_means)
            rows.append(dict(level="group", key=group, policy=policy, mean=float(np.mean(means)),
                             std=float(np.mean(stds)) if len(stds) == len(have) else math.nan,
                             n_seeds=min(len(d) for _, _, d in have), n_seeds_expected=len(expected_seeds),
                             ci95_low=lo, ci95_high=hi, n_tasks=len(have), n_tasks_expected=len(members),
                             boot95_low=blo, boot95_high=bhi,
                             min_evals=min(min_evals[t, policy] for t in members if (t, policy) in per_task)))
    return pd.DataFrame(rows, columns=list(AGGREGATE_COLUMNS))


def paper_aggregate(like=None):
    """The paper's numbers in the aggregate layout (groups derived as for ours; the paper used 3 seeds).

    With `like` (our summary), a group of which we have only some tasks is averaged over those same
    tasks in the paper too, so that "ours - paper" compares like with like (the n-tasks marker shows it).
    """
    import pandas as pd

    paper = paper_results()
    ours_tasks = {p: set(g["task"]) for p, g in like.groupby("policy")} if like is not None else {}
    # The paper follows DP3's protocol: 15 evaluations per run (epochs 0, 200, ..., 2800).
    rows = [dict(level="task", key=r.task, policy=r.policy, mean=r.mean, std=r.std, n_seeds=3, n_seeds_expected=3,
                 ci95_low=math.nan, ci95_high=math.nan, n_tasks=1, n_tasks_expected=1, boot95_low=math.nan,
                 boot95_high=math.nan, min_evals=15) for r in paper.itertuples()]
    for group in (*GROUPS, ALL):
        members = set(group_members(group))
        for policy in METHODS:
            subset = members & ours_tasks.get(policy, set())
            g = paper[(paper["policy"] == policy) & paper["task"].isin(subset or members)]
            rows.append(dict(level="group", key=group, policy=policy, mean=float(g["mean"].mean()),
                             std=float(g["std"].mean()), n_seeds=3, n_seeds_expected=3, ci95_low=math.nan,
                             ci95_high=math.nan, n_tasks=len(g), n_tasks_expected=len(members), boot95_low=math.nan,
                             boot95_high=math.nan, min_evals=15))
    return pd.DataFrame(rows, columns=list(AGGREGATE_COLUMNS))


COMPUTE_COLUMNS = ("policy", "runs", "hours", "minutes_median", "minutes_min", "minutes_max", "hardware")


def compute(summary):
    """Run time per policy and over all runs (policy "all"): what a set of results cost to make.

    Hours are the finished runs' own `wall_time_s` (training + evaluations, summed over sittings when a
    run was resumed) added up; demo generation, unfinished runs and the time between sittings are not in
    it. `hardware` lists what the runs computed on (runs per kind when they differ), so that the hours
    read as GPU-hours or as CPU core-hours (at one thread). The median and range per run show what one
    more run costs, and which runs shared their machine (the outliers).
    """
    import pandas as pd

    order = {p: i for i, p in enumerate(METHODS)}
    rows = []
    groups = sorted(summary.groupby("policy"), key=lambda pg: (order.get(pg[0], len(order)), pg[0]))
    for policy, g in [*groups, (ALL, summary)]:
        minutes = g["wall_time_s"] / 60
        kinds = g["hardware"].replace("", HARDWARE_NOT_RECORDED).value_counts().sort_index()
        hardware = (kinds.index[0] if len(kinds) == 1
                    else "; ".join(f"{kind} ({n} run{'' if n == 1 else 's'})" for kind, n in kinds.items()))
        rows.append(dict(policy=policy, runs=len(g), hours=float(g["wall_time_s"].sum() / 3600),
                         minutes_median=float(minutes.median()), minutes_min=float(minutes.min()),
                         minutes_max=float(minutes.max()), hardware=hardware))
    return pd.DataFrame(rows, columns=list(COMPUTE_COLUMNS))
