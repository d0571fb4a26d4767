"""The committed results/ are what the current code makes: the paper's tables from its per-task
numbers, and the study's tables from its committed summary. A change to the report that alters a
table (a caption, a rounding, a statistic) fails here until results/ is re-made with it.

The studies checked are the ones git tracks (a committed `results/<study>/summary.parquet`), never
whatever else lies in the folder: a quickstart or a sweep run in this checkout must not fail them."""

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from mbabench.cli import app

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results"
TEXT = (".md", ".tex", ".csv")


def _git(*args: str) -> subprocess.CompletedProcess | None:
    """A git command in the checkout, or None where there is no git or no checkout (a tarball, a wheel)."""
    try:
        res = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return res if res.returncode in (0, 1) else None


def committed_studies() -> list[str] | None:
    """The studies with a committed summary, from git's index; None outside a git checkout."""
    res = _git("ls-files", "--", "results/")
    if res is None:
        return None
    found = (re.fullmatch(r"results/([^/]+)/summary\.parquet", line) for line in res.stdout.splitlines())
    return sorted(m.group(1) for m in found if m and m.group(1) != "paper")


def _study_params():
    studies = committed_studies()
    if studies is None:
        return [pytest.param(None, marks=pytest.mark.skip(reason="not a git checkout: the committed studies are unknown"))]
    return studies


# The variance decomposition's intervals are a parametric bootstrap of 200 refits per row (a minute for two
# tasks); the check re-makes them with a few refits and compares everything the bootstrap does not touch:
# every other table, and the variance's point estimates. Its intervals are tested in tests/report/test_variance.py.
CHECK_BOOTSTRAP = 3
BOOTSTRAPPED = ("variance.md", "variance.tex")
INTERVAL_COLUMNS = re.compile(r".*_(low|high)$|n_bootstrap")


def _same_text_files(made: Path, committed: Path, remake: str, skip: tuple[str, ...] = ()) -> None:
    names = sorted(p.name for p in committed.iterdir() if p.suffix in TEXT and p.name not in skip)
    assert names, f"nothing committed under {committed}"
    stale = [n for n in names if not (made / n).exists() or (made / n).read_text() != (committed / n).read_text()]
    assert not stale, f"{committed} is stale ({', '.join(stale)}): re-make it with `{remake}`"


def test_the_committed_paper_tables_are_what_the_code_makes(tmp_path):
    remake = "mbabench report --paper-only --out results/paper --format latex,markdown,csv"
    res = CliRunner().invoke(app, ["report", "--paper-only", "--out", str(tmp_path), "--format", "latex,markdown,csv"],
                             env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    _same_text_files(tmp_path, RESULTS / "paper", remake)
    for name in ("aggregate", "paired", "paired_summary"):
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / f"{name}.parquet"),
                                      pd.read_parquet(RESULTS / "paper" / f"{name}.parquet"))


@pytest.mark.parametrize("study", _study_params())
def test_the_committed_study_tables_are_what_the_code_makes_from_its_summary(tmp_path, study):
    """A reader with a clone (no run folders) gets exactly the committed tables from the summary."""
    check_study(tmp_path, study)


def check_study(tmp_path: Path, study: str) -> None:
    tmp_path.mkdir(parents=True, exist_ok=True)
    shutil.copy(RESULTS / study / "summary.parquet", tmp_path / "summary.parquet")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("mbabench.report.variance.N_BOOTSTRAP", CHECK_BOOTSTRAP)
        res = CliRunner().invoke(app, ["report", "--study", study, "--from-summary", str(tmp_path / "summary.parquet"),
                                       "--out", str(tmp_path / "report"), "--format", "latex,markdown"],
                                 env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    _same_text_files(tmp_path / "report", RESULTS / study / "report",
                     f"mbabench report --study {study} --format latex,markdown (from the run folders)", skip=BOOTSTRAPPED)
    optional = [n for n in ("endpoints", "correlation") if (RESULTS / study / f"{n}.parquet").exists()]  # a study's
    for name in ("aggregate", "paired", "paired_summary", "sensitivity", *optional):
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "report" / f"{name}.parquet"),
                                      pd.read_parquet(RESULTS / study / f"{name}.parquet"))
    if (RESULTS / study / "variance.parquet").exists():
        made, committed = (pd.read_parquet(d / "variance.parquet") for d in (tmp_path / "report", RESULTS / study))
        points = [c for c in committed.columns if not INTERVAL_COLUMNS.fullmatch(c)]
        pd.testing.assert_frame_equal(made[points], committed[points])


def _quickstart_report_step() -> tuple[str, list[str]]:
    """The quickstart's default output folder and its `mbabench report` arguments, read from the script."""
    script = (ROOT / "scripts" / "quickstart.sh").read_text()
    out = re.search(r"^OUT=\$\{OUT:-([^}]+)\}", script, re.M).group(1)
    line = next(ln for ln in script.splitlines() if "-m mbabench report" in ln)
    args = shlex.split(line.replace("$OUT", out))
    return out, args[args.index("report"):]


def test_the_quickstart_writes_where_git_ignores_and_leaves_the_committed_checks_passing(tmp_path, monkeypatch):
    """The README's two commands in either order: the quickstart's report lands in a git-ignored folder,
    and the committed-results checks that follow in the same process still pass."""
    from report_tree import make_run

    out, report_args = _quickstart_report_step()
    assert not Path(out).is_absolute() and Path(out).parts[0] != "results", f"the quickstart writes into results/ ({out})"
    if _git("rev-parse", "--git-dir") is not None:
        probe = [f"{out}/report/table1.md", f"{out}/metaworld/drawer-open/dp3/cpu/seed0/result.json"]
        ignored = _git("check-ignore", "--no-index", *probe).stdout.split()
        assert ignored == probe, f"git would see the quickstart's files: {sorted(set(probe) - set(ignored))}"
    before = committed_studies()
    monkeypatch.chdir(tmp_path)
    for policy, rates in (("dp3", [0.0, 0.6, 0.5]), ("dp3_mba", [0.0, 0.7, 0.8])):
        make_run(Path(out), "metaworld/drawer-open", policy, 0, rates, profile="cpu")
    res = CliRunner().invoke(app, report_args, env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert (tmp_path / out / "report" / "table1.md").exists()
    assert committed_studies() == before
    for study in before or []:
        check_study(tmp_path / f"check-{study}", study)
