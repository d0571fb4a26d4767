"""The headroom study's design, recomputed: its task rule on the paper's numbers, and the power calculation.

    python scripts/study_design.py [--summary results/mba-cpu/summary.parquet]

Prints the tasks the rule selects (compare with studies/mba-headroom.yaml), the paper's gain on them, the
spread the first CPU study observed, and the simulated power of the two-sided Wilcoxon and t tests (alpha
0.05, 3 seeds per task) for several task counts and effects (mbabench/report/design.py has the model).
"""

import argparse

import numpy as np

from mbabench.report import read_summary
from mbabench.report.design import headroom_tasks, observed_spread, paper_gains, simulate_power


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--summary", default="results/mba-cpu/summary.parquet", help="the study whose spread is used")
    ap.add_argument("--sims", type=int, default=4000)
    args = ap.parse_args()
    tasks = headroom_tasks()
    gains = paper_gains(tasks)
    print(f"rule: paper DP3 <= 90% and (paper DP3 > 10% or paper DP3+MBA > 10%): {len(tasks)} MetaWorld tasks")
    for t, g in zip(tasks, gains):
        print(f"  {t:30s} paper gain {g:+.0f}")
    print(f"paper's gain on them: mean {gains.mean():+.1f}, SD {gains.std(ddof=1):.1f} points")
    sd_tasks, sd_seed = observed_spread(read_summary(args.summary))
    print(f"spread in {args.summary}: SD over tasks of the per-task mean delta {sd_tasks:.1f}, "
          f"seed-to-seed SD of delta within a task {sd_seed:.1f} (RMS over tasks)")
    effects = {"the paper's mean over its 57 tasks": 7.4, "the paper's mean on the headroom tasks": gains.mean(),
               "half of that": gains.mean() / 2}
    print("simulated power, two-sided alpha 0.05, 3 seeds per task (Wilcoxon / t test):")
    for label, effect in effects.items():
        cells = []
        for n in (7, 10, 15, 20, 22, 25, 30):
            p = simulate_power(n, effect, sd_tasks, sd_seed, sims=args.sims)
            cells.append(f"{n}: {p.wilcoxon:.2f}/{p.t_test:.2f}")
        print(f"  effect {effect:+.1f} ({label}), our spread: " + ", ".join(cells))
    p = simulate_power(len(tasks), gains.mean() / 2, gains.std(ddof=1), sd_seed, sims=args.sims)
    print(f"  effect {gains.mean() / 2:+.1f} with the paper's own task spread (SD {gains.std(ddof=1):.1f}) at "
          f"{len(tasks)} tasks: {p.wilcoxon:.2f}/{p.t_test:.2f}")
    needed = next((n for n in range(5, 61) if simulate_power(n, 7.4, sd_tasks, sd_seed, sims=args.sims).wilcoxon >= 0.8),
                  None)
    print(f"tasks needed for 80% Wilcoxon power at +7.4 with our spread: {needed}")


if __name__ == "__main__":
    np.set_printoptions(precision=2)
    main()
