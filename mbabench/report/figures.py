"""Figures of the report: learning curves (PNG and PDF)."""

from __future__ import annotations

from pathlib import Path

from mbabench import constants as C
from mbabench.report.aggregation import GROUPS, METHODS
from mbabench.results import read_table


def learning_curves(results: Path, summary, out_stem: Path) -> list[Path]:
    """Success rate vs epoch (mean over seeds, then over the group's tasks), one panel per group, base vs +MBA."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    from mbabench.results import RunKey

    frames = []
    for r in summary.itertuples():
        ev = read_table(RunKey(r.task, r.policy, r.profile, int(r.seed)).folder(results), C.RUN_EVALS)
        if len(ev):
            frames.append(pd.DataFrame({"group": r.group, "task": r.task, "policy": r.policy, "seed": r.seed,
                                        "epoch": ev["epoch"].to_numpy(), "success": 100 * ev["success_rate"].to_numpy()}))
    if not frames:
        return []
    df = pd.concat(frames, ignore_index=True)
    per_task = df.groupby(["group", "policy", "task", "epoch"], as_index=False)["success"].mean()
    curves = per_task.groupby(["group", "policy", "epoch"], as_index=False)["success"].mean()
    groups = [g for g in GROUPS if g in set(curves["group"])]
    fig, axes = plt.subplots(1, len(groups), figsize=(3.2 * len(groups), 2.8), squeeze=False)
    colors = {"dp3": "tab:blue", "dp3_mba": "tab:red", "dp": "tab:green", "dp_mba": "tab:orange"}
    for ax, g in zip(axes[0], groups):
        for policy in METHODS:
            c = curves[(curves["group"] == g) & (curves["policy"] == policy)]
            if len(c):
                ax.plot(c["epoch"], c["success"], color=colors[policy], linestyle="-" if "mba" in policy else "--",
                        marker="o", markersize=2.5, label=METHODS[policy])
        n = per_task[per_task["group"] == g]["task"].nunique()
        ax.set_title(f"{GROUPS[g]} ({n} task{'s' if n != 1 else ''})", fontsize=9)
        ax.set_xlabel("epoch")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate (%)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    paths = []
    for ext in ("png", "pdf"):
        path = out_stem.with_suffix(f".{ext}")
        from mbabench.io import atomic_path

        with atomic_path(path, suffix=f".{ext}") as tmp:
            fig.savefig(tmp, dpi=150, format=ext)
        paths.append(path)
    plt.close(fig)
    return paths
