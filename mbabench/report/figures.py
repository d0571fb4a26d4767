"""Figures of the report (PNG and PDF): learning curves, and the forest plot of paired differences."""

from __future__ import annotations

from pathlib import Path

from mbabench import constants as C
from mbabench.report.aggregation import GROUPS, METHODS, SUITE_NAMES, method_name, policy_order
from mbabench.report.tables import task_title


COLORS = {"dp3": "tab:blue", "dp3_mba": "tab:red", "dp": "tab:green", "dp_mba": "tab:orange"}
OTHER_COLORS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")  # plug-ins, in turn


def _color(policy: str) -> str:
    if policy in COLORS:
        return COLORS[policy]
    base = policy.removesuffix(C.MBA_SUFFIX)
    return OTHER_COLORS[(sum(map(ord, base)) * 2 + (base != policy)) % len(OTHER_COLORS)]


def _eval_curves(summary):
    """Every evaluation of every finished run: group, task, policy, seed, epoch, success (%).

    From the summary's learning-curve columns (`eval_epochs`, `eval_success_pct`), so the figures are
    re-made from a committed summary.parquet as well as from the run folders."""
    import pandas as pd

    frames = [pd.DataFrame({"group": r.group, "task": r.task, "policy": r.policy, "seed": r.seed,
                            "epoch": [int(e) for e in r.eval_epochs], "success": [float(x) for x in r.eval_success_pct]})
              for r in summary.itertuples() if len(r.eval_epochs)]
    return pd.concat(frames, ignore_index=True) if frames else None


def _plot_policy(ax, c, policy: str) -> None:
    ax.plot(c["epoch"], c["success"], color=_color(policy), linestyle="-" if policy.endswith(C.MBA_SUFFIX) else "--",
            marker="o", markersize=2.5, label=method_name(policy))


def _finish(fig, axes, out_stem: Path) -> list[Path]:
    for ax in axes[:, 0]:
        ax.set_ylabel("success rate (%)")
    handles = {}
    for ax in axes.flat:  # the legend names every policy drawn in any panel
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    paper_order = list(METHODS.values())  # the built-ins in the paper's order, then the others by name
    labels = sorted(handles, key=lambda lab: (paper_order.index(lab) if lab in paper_order else len(paper_order), lab))
    fig.legend([handles[lab] for lab in labels], labels, fontsize=7, loc="upper center", ncol=4, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / fig.get_figheight()))  # the legend above the panels, hiding no point
    return _save(fig, out_stem)


def learning_curves(summary, out_stem: Path) -> list[Path]:
    """Success rate vs epoch (mean over seeds, then over the group's tasks), one panel per group, base vs +MBA.

    A panel's title gives each policy's task count when they differ: a group mean over different
    tasks is not a comparison, and `task_curves` shows the tasks one by one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = _eval_curves(summary)
    if df is None:
        return []
    per_task = df.groupby(["group", "policy", "task", "epoch"], as_index=False)["success"].mean()
    curves = per_task.groupby(["group", "policy", "epoch"], as_index=False)["success"].mean()
    groups = [g for g in GROUPS if g in set(curves["group"])]
    fig, axes = plt.subplots(1, len(groups), figsize=(3.2 * len(groups), 2.8), squeeze=False)
    for ax, g in zip(axes[0], groups):
        for policy in policy_order(curves["policy"]):
            c = curves[(curves["group"] == g) & (curves["policy"] == policy)]
            if len(c):
                _plot_policy(ax, c, policy)
        counts = per_task[per_task["group"] == g].groupby("policy")["task"].nunique()
        counts = {method_name(p): int(counts[p]) for p in policy_order(counts.index)}
        if len(set(counts.values())) == 1:
            n = next(iter(counts.values()))
            ax.set_title(f"{GROUPS[g]} ({n} task{'s' if n != 1 else ''})", fontsize=9)
        else:
            ax.set_title(f"{GROUPS[g]}\n(tasks: {', '.join(f'{m} {n}' for m, n in counts.items())})", fontsize=8)
        ax.set_xlabel("epoch")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    return _finish(fig, axes, out_stem)


def task_curves(summary, out_stem: Path, columns: int | None = None) -> list[Path]:
    """Success rate vs epoch per task: each policy's mean over seeds, shaded between the lowest and the
    highest seed, so a reader sees where along training +MBA and its base part (or do not)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = _eval_curves(summary)
    if df is None:
        return []
    tasks = sorted(set(df["task"]))
    cols = min(columns or (4 if len(tasks) <= 16 else 8), len(tasks))
    rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 2.4 * rows + 0.4), squeeze=False)
    for ax, task in zip(axes.flat, tasks):
        seeds = []
        for policy in policy_order(df["policy"]):
            runs = df[(df["task"] == task) & (df["policy"] == policy)]
            if runs.empty:
                continue
            c = runs.groupby("epoch", as_index=False)["success"].agg(success="mean", low="min", high="max")
            _plot_policy(ax, c, policy)
            if runs["seed"].nunique() > 1:
                ax.fill_between(c["epoch"], c["low"], c["high"], color=_color(policy), alpha=0.15, linewidth=0)
            seeds.append((method_name(policy), runs["seed"].nunique()))
        counts = {n for _, n in seeds}
        if len(seeds) > 1 and len(counts) == 1:  # the usual case: one short title
            n = counts.pop()
            ax.set_title(f"{task_title(task)} ({n} seed{'s' if n != 1 else ''} each)", fontsize=8)
        else:  # a second line: four policies' counts do not fit beside the task's name
            ax.set_title(f"{task_title(task)}\n(seeds: {', '.join(f'{m} {n}' for m, n in seeds)})", fontsize=8)
        ax.set_xlabel("epoch", fontsize=8)
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(tasks):]:
        ax.set_visible(False)
    return _finish(fig, axes, out_stem)


def _save(fig, out_stem: Path) -> list[Path]:
    import matplotlib.pyplot as plt

    from mbabench.io import atomic_path

    paths = []
    for ext in ("png", "pdf"):
        path = out_stem.with_suffix(f".{ext}")
        with atomic_path(path, suffix=f".{ext}") as tmp:
            # No creation date or version stamp: the same numbers give the same committed file.
            fig.savefig(tmp, dpi=150, format=ext, metadata={"CreationDate": None} if ext == "pdf" else {"Software": None})
        paths.append(path)
    plt.close(fig)
    return paths


def forest_plot(deltas, summary_rows, out_stem: Path, tie: float, task_sets: dict[str, list[str]] | None = None,
                primary_rows=None) -> list[Path]:
    """Per-task paired Δ (+MBA − base, points) with 95% CIs, ours next to the paper's, one panel per pair;
    the last row of each panel is the mean over tasks with its CI over tasks. Band: the |Δ| ≤ tie zone.

    With a study's `task_sets` (the first the primary) the mean row is the primary endpoint, from
    `primary_rows` (the endpoints rows), for a pair that has it (else the mean over its tasks, as without
    sets), and the tasks of its other sets, or of none, are labelled so."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mbabench.report.paired import ALL_TASKS, SAME_TASKS, floor_rows, pair_name, pairs_in
    from mbabench.report.tables import task_title
    from mbabench.tasks import all_tasks

    pairs = pairs_in(deltas)
    if not pairs:
        return []
    has_ours = (deltas["source"] == "ours").any()
    primary = next(iter(task_sets or {}), None)
    set_of = {t: name for name, tasks in list((task_sets or {}).items())[1:] for t in tasks}
    in_primary = set((task_sets or {}).get(primary, ()))
    order = {t.id: i for i, t in enumerate(all_tasks())}
    style = {"ours": dict(color="tab:red", marker="o", label="ours"),
             "paper": dict(color="0.35", marker="D", mfc="none", label="paper")}
    n_rows = max(len(set(deltas[(deltas["base"] == b) & (deltas["mba"] == m)
                                & (deltas["source"] == ("ours" if has_ours else "paper"))]["task"])) for b, m in pairs) + 1
    fig, axes = plt.subplots(1, len(pairs), figsize=(4.2 * len(pairs), max(2.4, 0.9 + 0.2 * n_rows)), squeeze=False)
    for ax, (base, mba) in zip(axes[0], pairs):
        d = deltas[(deltas["base"] == base) & (deltas["mba"] == mba)]
        tasks = sorted(set(d[d["source"] == ("ours" if has_ours else "paper")]["task"]), key=order.get)
        y = {t: len(tasks) - i for i, t in enumerate(tasks)}
        lead = "ours" if has_ours else "paper"
        means = [r for r in (primary_rows or []) if (r["source"], r["base"], r["mba"], r["scope"]) == (lead, base, mba, primary)]
        pooled = not means  # no primary endpoint for this pair (none of its tasks in the primary set): its tasks' mean
        ax.axvspan(-tie, tie, color="0.92", zorder=0)
        ax.axvline(0, color="0.5", linewidth=0.8, zorder=1)
        for k, source in enumerate(("ours", "paper")):
            off = (0.15 if k == 0 else -0.15) if has_ours else 0.0
            rows = d[(d["source"] == source) & d["task"].isin(tasks)]
            if rows.empty:
                continue
            ys = [y[t] + off for t in rows["task"]]
            xerr = [(rows["delta"] - rows["ci95_low"]).fillna(0).to_numpy(), (rows["ci95_high"] - rows["delta"]).fillna(0).to_numpy()]
            ax.errorbar(rows["delta"], ys, xerr=xerr, linestyle="none", markersize=3.5, capsize=0, elinewidth=1,
                        **style[source])
            if pooled:
                rows_of, scope = summary_rows, (SAME_TASKS if (source == "paper" and has_ours) else ALL_TASKS)
            else:
                rows_of, scope = primary_rows, primary
            s = [r for r in rows_of if (r["source"], r["base"], r["mba"], r["scope"]) == (source, base, mba, scope)]
            if s:
                r = s[0]
                ax.errorbar([r["delta_mean"]], [off], xerr=[[r["delta_mean"] - r["ci95_low"]], [r["ci95_high"] - r["delta_mean"]]],
                            linestyle="none", markersize=5, capsize=2, elinewidth=1.5,
                            **{**style[source], "label": None})
        labels = [task_title(t) if t.startswith("metaworld/") else f"{SUITE_NAMES[t.split('/')[0]]} {task_title(t)}" for t in tasks]
        floor = set(floor_rows(d)["task"])
        labels = [f"{label} (floor)" if t in floor else label for t, label in zip(tasks, labels)]
        if primary:
            labels = [label if t in in_primary else f"{label} ({set_of.get(t, 'in no task set')})"
                      for t, label in zip(tasks, labels)]
        mean = f"mean ({len(tasks)} tasks)" if pooled else f"mean, {primary} ({means[0]['n_tasks']} tasks)"
        ax.set_yticks([0] + [y[t] for t in tasks], [mean] + labels, fontsize=6)
        ax.axhline(0.5, color="0.7", linewidth=0.6)
        ax.set_ylim(-0.8, len(tasks) + 0.8)
        ax.set_xlabel("Δ top-5 success (points)", fontsize=8)
        ax.set_title(pair_name(base, mba), fontsize=9)
        ax.tick_params(axis="x", labelsize=7)
        ax.grid(axis="x", alpha=0.3)
    handles, labels = axes[0][-1].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="upper center", ncol=2, frameon=False)  # above the panels, hiding no point
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / fig.get_figheight()))
    return _save(fig, out_stem)


def delta_scatter(deltas, task_sets: dict[str, list[str]], correlations, out_stem: Path) -> list[Path]:
    """Our per-task Δ (with its CI over seeds) against the paper's, one panel per pair, coloured by group,
    over the study's task sets; the diagonal is "ours = paper", ρ is in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mbabench.report.paired import pair_name

    tasks = [t for ts in task_sets.values() for t in ts]
    ours_all = deltas[(deltas["source"] == "ours") & deltas["task"].isin(tasks)]
    pairs = list(dict.fromkeys(zip(ours_all["base"], ours_all["mba"])))
    if not pairs:
        return []
    primary = next(iter(task_sets))
    fig, axes = plt.subplots(1, len(pairs), figsize=(4.4 * len(pairs), 4.2), squeeze=False)
    colours = dict(zip(GROUPS, ("tab:blue", "tab:green", "tab:orange", "tab:red", "tab:purple", "tab:brown")))
    for ax, (base, mba) in zip(axes[0], pairs):
        ours = ours_all[(ours_all["base"] == base) & (ours_all["mba"] == mba)].set_index("task")
        paper = deltas[(deltas["source"] == "paper") & (deltas["base"] == base) & (deltas["mba"] == mba)].set_index("task")
        both = ours.merge(paper[["delta"]], left_index=True, right_index=True, suffixes=("", "_paper"))
        lo, hi = min(both["delta"].min(), both["delta_paper"].min(), -5), max(both["delta"].max(), both["delta_paper"].max(), 5)
        ax.plot([lo, hi], [lo, hi], color="0.6", linewidth=0.8, linestyle="--", zorder=0)
        ax.axhline(0, color="0.8", linewidth=0.6, zorder=0)
        for task, r in both.iterrows():
            primary_task = task in task_sets[primary]
            err = [[r["delta"] - r["ci95_low"]], [r["ci95_high"] - r["delta"]]] if r["ci95_low"] == r["ci95_low"] else None
            ax.errorbar([r["delta_paper"]], [r["delta"]], yerr=err, marker="o" if primary_task else "s", markersize=4,
                        color=colours.get(r["group"], "0.3"), mfc=None if primary_task else "none", elinewidth=0.7,
                        linestyle="none")
            ax.annotate(task_title(task), (r["delta_paper"], r["delta"]), fontsize=5, xytext=(2, 2),
                        textcoords="offset points", color="0.3")
        c = correlations[(correlations["base"] == base) & (correlations["mba"] == mba) & (correlations["scope"] == primary)]
        rho = (f"; {primary}: ρ = {c['spearman_rho'].iloc[0]:+.2f}, p = {c['permutation_p'].iloc[0]:.2g}"
               if len(c) and c["spearman_rho"].iloc[0] == c["spearman_rho"].iloc[0] else "")
        ax.set_title(f"{pair_name(base, mba)}{rho}", fontsize=8)
        ax.set_xlabel("paper's Δ (points)", fontsize=8)
        ax.set_ylabel("our Δ top-5 (points), 95% CI over seeds", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    handles = [plt.Line2D([], [], marker="o", linestyle="none", color=colours[g], label=g.replace("_", " "))
               for g in GROUPS if g in set(ours_all["group"])]
    if len(task_sets) > 1:
        handles.append(plt.Line2D([], [], marker="s", mfc="none", linestyle="none", color="0.3",
                                  label=", ".join(list(task_sets)[1:])))
    fig.legend(handles=handles, fontsize=7, loc="upper center", ncol=len(handles), frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / fig.get_figheight()))
    return _save(fig, out_stem)


VARIANCE_COLORS = {"demo": "tab:purple", "seed": "tab:cyan", "residual": "0.75"}
VARIANCE_LABELS = {"demo": "demo set", "seed": "training seed", "residual": "residual"}


def variance_bars(rows, out_stem: Path) -> list[Path]:
    """Stacked bars of the variance components (points²) per task and pooled, one panel per score (each policy's
    top-5, each pair's Δ); a black tick marks the evaluation episodes' binomial variance (part of the bar)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mbabench.report.stats_tables import variance_quantity

    scores = list(dict.fromkeys((r["quantity"], r["policy"], r["base"]) for r in rows))
    if not scores:
        return []
    n_bars = max(sum((r["quantity"], r["policy"], r["base"]) == s for r in rows) for s in scores)
    fig, axes = plt.subplots(1, len(scores), figsize=(max(2.2, 0.7 * n_bars + 1.2) * len(scores), 3.2), squeeze=False)
    for ax, score in zip(axes[0], scores):
        block = [r for r in rows if (r["quantity"], r["policy"], r["base"]) == score]
        x = range(len(block))
        bottom = [0.0] * len(block)
        for comp in ("demo", "seed", "residual"):
            heights = [max(0.0, r[f"{comp}_var"]) for r in block]
            ax.bar(x, heights, bottom=bottom, color=VARIANCE_COLORS[comp], label=VARIANCE_LABELS[comp], width=0.6)
            bottom = [b + h for b, h in zip(bottom, heights)]
        ax.scatter(x, [r["episodes_var"] for r in block], marker="_", s=300, color="black", zorder=3,
                   label="evaluation episodes (binomial)")
        ax.set_xticks(list(x), ["pooled" if r["level"] != "task" else task_title(r["task"]) for r in block],
                      rotation=30, ha="right", fontsize=7)
        ax.set_title(variance_quantity(block[0]), fontsize=9)
        ax.set_ylim(bottom=0)
        ax.tick_params(axis="y", labelsize=7)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("variance (points²)", fontsize=8)
    handles, labels = axes[0][0].get_legend_handles_labels()
    order = [*range(1, len(labels)), 0]  # the three components first, the binomial marker last
    fig.legend([handles[i] for i in order], [labels[i] for i in order], fontsize=7, loc="upper center", ncol=4,
               frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / fig.get_figheight()))
    return _save(fig, out_stem)
