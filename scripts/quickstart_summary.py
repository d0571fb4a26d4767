"""The quickstart's last screen: per policy, success at every evaluation (the learning curve), top-5
and final success next to the paper's number for the task, the wall time of each run, and the curves
measured before on two CPUs: a run repeats bit for bit only on the same CPU kernels and thread count
(docs/determinism.md), so another machine's curve is expected within that range, not equal to it."""

import sys
from pathlib import Path

from mbabench import constants as C
from mbabench import results
from mbabench.environment import cpu_model_and_flags
from mbabench.report.aggregation import paper_results

# Success (%) at epochs 0 / 10 / 20 of the default quickstart (drawer-open, cpu profile, seed 0), per CPU.
MEASURED = {"metaworld/drawer-open": {
    "dp3": {"Intel Xeon (AMX)": (0, 60, 50), "AMD EPYC (Zen 5, AVX-512, no AMX)": (0, 60, 60)},
    "dp3_mba": {"Intel Xeon (AMX)": (0, 70, 80), "AMD EPYC (Zen 5, AVX-512, no AMX)": (0, 60, 70)},
}}


def expected_lines(task: str) -> list[str]:
    """The measured curves of `task` as ranges per evaluation, with the CPUs they came from."""
    lines = []
    for policy, by_cpu in MEASURED.get(task, {}).items():
        curves = list(by_cpu.values())
        ranges = " / ".join(f"{min(c)}" if min(c) == max(c) else f"{min(c)}–{max(c)}" for c in zip(*curves))
        per_cpu = "; ".join(f"{cpu} " + "/".join(map(str, c)) for cpu, c in by_cpu.items())
        lines.append(f"  {policy}: {ranges} % ({per_cpu})")
    return lines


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
    expected = expected_lines(task)
    if expected:
        print(f"\nMeasured before (success % at each evaluation; this machine: {cpu_model_and_flags()[0]}):")
        print("\n".join(expected))
        print("Runs repeat bit for bit on one machine; another CPU's kernels give other, statistically equal curves.")
    print("\nTop-5 averages the evaluations so far, the untrained epoch-0 one included (DP3's rule). One seed and")
    print("10 episodes cannot show an MBA gain either way; the paper profile and 3 seeds can (README).")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
