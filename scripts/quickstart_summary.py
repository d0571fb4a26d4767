"""The quickstart's last screen: per policy, success at every evaluation (the learning curve), top-5
and final success next to the paper's number for the task, and the wall time of each run."""

import sys
from pathlib import Path

from mbabench import constants as C
from mbabench import results
from mbabench.report.aggregation import paper_results


def main(out: str, task: str) -> None:
    suite, name = task.split("/", 1)
    paper = paper_results()
    paper = paper[paper["task"] == task].set_index("policy")
    print(f"\n{task}: our cpu-profile runs (seed 0, 10 episodes per evaluation) vs the paper (3 seeds, full protocol)\n")
    print(f"| policy | success by epoch (learning curve) | top-5 | final | paper | wall min |")
    print("|---|---|---|---|---|---|")
    for folder in sorted(Path(out).glob(f"{suite}/{name}/*/*/seed*")):
        if not results.is_done(folder):
            continue
        r = results.RunResult.read(folder)
        evals = results.read_table(folder, C.RUN_EVALS)
        curve = "  ".join(f"ep{int(e)}: {s:.0%}" for e, s in zip(evals["epoch"], evals["success_rate"]))
        bar = " ".join("▁▂▃▄▅▆▇█"[min(7, int(s * 8))] for s in evals["success_rate"])
        ref = f"{paper.loc[r.policy, 'mean']:.0f}% ± {paper.loc[r.policy, 'std']:.0f}" if r.policy in paper.index else "n/a"
        print(f"| {r.policy} | {curve}  {bar} | {r.top5_success:.0%} | {r.final_success:.0%} | {ref} | {r.wall_time_s / 60:.1f} |")
    print("\nTop-5 averages the evaluations so far, the untrained epoch-0 one included (DP3's rule). One seed and")
    print("10 episodes cannot show an MBA gain either way; the paper profile and 3 seeds can (README).")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
