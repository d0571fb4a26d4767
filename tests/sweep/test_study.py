"""Named studies: the repository's study file, one-line errors for unknown or malformed studies, and a
study's runs landing in the same run folders as the equivalent plain sweeps."""

import os
import sys
import textwrap
from pathlib import Path

import fake_trainer
import pytest
from rich.console import Console

from mbabench import cli
from mbabench.errors import MbabenchError
from mbabench.profiles import parse_overrides
from mbabench.sweep.local import run_local
from mbabench.sweep.plan import make_plan
from mbabench.sweep.study import load_study

QUIET = Console(file=open(os.devnull, "w"))

STUDY = """\
name: pilot
description: two grids with different overrides
profile: smoke
out: {out}
overrides:
  eval.episodes: 3
grids:
  - tasks: [metaworld/reach, metaworld/push]
    policies: [dp3, dp3_mba]
    seeds: [0, 1]
    overrides: {{training.num_epochs: 2, dp3.unet.down_dims: [8, 16]}}
  - tasks: [metaworld/reach]
    policies: [dp]
    seeds: [1]
"""


def _write(tmp_path, text, name="pilot"):
    path = tmp_path / "studies" / f"{name}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


def _main(monkeypatch, capsys, *args):
    monkeypatch.setattr(sys, "argv", ["mbabench", *args])
    with pytest.raises(SystemExit) as e:
        cli.main()
    return e.value.code, capsys.readouterr().err.strip()


def test_the_repository_study_is_valid_and_is_the_issue_grid():
    st = load_study("mba-cpu")
    assert (st.name, st.profile, st.out) == ("mba-cpu", "cpu", Path("results/mba-cpu"))
    dp3, dp = st.grids
    assert set(dp3.tasks) >= {"metaworld/disassemble", "metaworld/bin-picking", "metaworld/sweep-into",
                              "metaworld/dial-turn", "metaworld/box-close", "metaworld/drawer-open"}
    assert len(dp3.tasks) == 7 and dp3.policies == ("dp3", "dp3_mba") and dp3.seeds == (0, 1, 2)
    assert len(dp.tasks) == 2 and set(dp.tasks) <= set(dp3.tasks) and dp.policies == ("dp", "dp_mba")
    assert dp.seeds == (0, 1, 2)
    for g in st.grids:
        assert int(g.overrides["eval.episodes"]) >= 20
    assert sum(len(p.runs) for p, _ in st.plans()) == 7 * 2 * 3 + 2 * 2 * 3


@pytest.mark.parametrize("text, message", [
    ("name: pilot\nprofile: smoke\ngrids: [\n", "is not valid YAML (line"),
    ("- just a list\n", "expected a mapping"),
    ("name: pilot\nprofile: smoke\nseed: 3\ngrids: []\n", "unknown key(s) seed"),
    ("name: pilot\nprofile: smoke\n", "missing key(s) grids"),
    ("name: other\nprofile: smoke\ngrids: [{tasks: [metaworld/reach], policies: [dp3], seeds: [0]}]\n", "differs from the file name"),
    ("name: pilot\nprofile: laptop\ngrids: [{tasks: [metaworld/reach], policies: [dp3], seeds: [0]}]\n", "unknown profile 'laptop'"),
    ("name: pilot\nprofile: smoke\ngrids: []\n", "'grids' must be a non-empty list"),
    ("name: pilot\nprofile: smoke\ngrids: [{tasks: [metaworld/reach], policies: [dp3]}]\n", "keys must be tasks, policies, seeds"),
    ("name: pilot\nprofile: smoke\ngrids: [{tasks: [metaworld/reach], policies: [dp3], seeds: [zero]}]\n",
     "'seeds' must be a list of integers from 0 to 4294967295"),
    ("name: pilot\nprofile: smoke\ngrids: [{tasks: [metaworld/reach], policies: [dp3], seeds: [4294967296]}]\n",
     "'seeds' must be a list of integers from 0 to 4294967295"),
    ("name: pilot\nprofile: smoke\ngrids: [{tasks: [metaworld/nope], policies: [dp3], seeds: [0]}]\n", "grid 1: unknown task"),
    ("name: pilot\nprofile: smoke\ngrids: [{tasks: [metaworld/reach], policies: [dp4], seeds: [0]}]\n", "pilot.yaml, grid 1: unknown policy 'dp4'"),
    ("name: pilot\nprofile: smoke\noverrides: {training.nope: 1}\ngrids: [{tasks: [metaworld/reach], policies: [dp3], seeds: [0]}]\n",
     "unknown field 'nope'"),
])
def test_a_malformed_study_file_is_one_line(monkeypatch, capsys, tmp_path, text, message):
    monkeypatch.chdir(tmp_path)
    _write(tmp_path, text)
    code, err = _main(monkeypatch, capsys, "sweep", "--study", "pilot", "--dry-run")
    assert code == 2 and message in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize("args, message", [
    (["sweep", "--study", "no-such-study", "--dry-run"], "unknown study 'no-such-study'; known: "),
    (["sweep", "--study", "missing/file.yaml", "--dry-run"], "study file not found: missing/file.yaml"),
    (["sweep", "--study", "mba-cpu", "--suite", "metaworld", "--dry-run"], "--study fixes the tasks and the profile"),
    (["sweep", "--study", "mba-cpu", "--tasks", "metaworld/reach", "--dry-run"], "has no task metaworld/reach"),
    (["report", "--study", "no-such-study"], "unknown study 'no-such-study'"),
    (["report", "--study", "mba-cpu", "--profile", "paper"], "is profile 'cpu', not 'paper'"),
])
def test_unknown_study_and_bad_combinations_are_one_line(monkeypatch, capsys, tmp_path, args, message):
    monkeypatch.chdir(tmp_path)
    code, err = _main(monkeypatch, capsys, *args)
    assert code == 2 and message in err and len(err.splitlines()) == 1, err


def test_a_study_lands_in_the_same_run_folders_as_the_equivalent_plain_sweeps(monkeypatch, tmp_path):
    fake_trainer.importable_in_workers(monkeypatch)
    study_out, plain_out = tmp_path / "study", tmp_path / "plain"
    _write(tmp_path, STUDY.format(out=study_out))
    st = load_study(str(tmp_path / "studies" / "pilot.yaml"))
    grids = st.plans()
    # The plain sweeps a user would type for the same two grids.
    plain = [(make_plan(tasks="metaworld/reach,metaworld/push", policies="dp3,dp3_mba", seeds="0,1", profile="smoke",
                        out=plain_out, overrides=parse_overrides(
                            ["eval.episodes=3", "training.num_epochs=2", "dp3.unet.down_dims=8,16"])),
              parse_overrides(["eval.episodes=3", "training.num_epochs=2", "dp3.unet.down_dims=8,16"])),
             (make_plan(tasks="metaworld/reach", policies="dp", seeds="1", profile="smoke", out=plain_out,
                        overrides=parse_overrides(["eval.episodes=3"])), parse_overrides(["eval.episodes=3"]))]
    assert [(set(p.runs), o) for p, o in grids] == [(set(p.runs), o) for p, o in plain]  # same keys, same --set strings
    # Only the order differs: seed 0 of every task and policy first, the pair of a task and seed together.
    assert [str(k) for k in grids[0][0].runs[:4]] == ["metaworld/reach/dp3/smoke/seed0", "metaworld/reach/dp3_mba/smoke/seed0",
                                                       "metaworld/push/dp3/smoke/seed0", "metaworld/push/dp3_mba/smoke/seed0"]
    for plans in (grids, plain):
        for plan, overrides in plans:
            outcome = run_local(plan, demos=Path("unused"), trainer=fake_trainer.TRAINER, console=QUIET, poll_s=0.05,
                                retries=0, overrides=overrides)
            assert outcome.ok and len(outcome.ran) == len(plan)

    def finished(root):
        return sorted(str(p.parent.relative_to(root)) for p in root.rglob("result.json"))

    assert finished(study_out) == finished(plain_out)
    assert len(finished(study_out)) == 2 * 2 * 2 + 1
    assert "metaworld/reach/dp/smoke/seed1" in finished(study_out)


def test_study_filters_keep_a_subset_and_the_dry_run_shows_it(monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)
    _write(tmp_path, STUDY.format(out=tmp_path / "s"))
    pilot = load_study("pilot").plans(seeds="0", policies="dp3,dp3_mba", out=tmp_path / "p")
    assert [k.seed for p, _ in pilot for k in p.runs] == [0] * 4 and all(p.out == tmp_path / "p" for p, _ in pilot)
    with pytest.raises(MbabenchError, match="leave no run"):
        load_study("pilot").plans(seeds="5")
    monkeypatch.setattr(sys, "argv", ["mbabench", "sweep", "--study", "pilot", "--seeds", "1", "--dry-run"])
    cli.main()
    out = capsys.readouterr().out
    assert "5 runs planned, 5 to do" in out and not (tmp_path / "s").exists()


def test_report_of_an_unfinished_study_says_so_in_every_caption(monkeypatch, capsys, tmp_path):
    fake_trainer.importable_in_workers(monkeypatch)
    monkeypatch.chdir(tmp_path)
    moved = tmp_path / "elsewhere"  # the run folders live outside the study's `out`: report --study --results
    _write(tmp_path, STUDY.format(out=tmp_path / "s"))
    for plan, overrides in load_study("pilot").plans(seeds="0", out=moved):  # 4 of the study's 9 runs
        assert run_local(plan, demos=Path("unused"), trainer=fake_trainer.TRAINER, console=QUIET, poll_s=0.05,
                         retries=0, overrides=overrides).ok
    monkeypatch.setattr(sys, "argv", ["mbabench", "report", "--study", "pilot", "--results", str(moved),
                                      "--format", "markdown", "--out", str(tmp_path / "rep")])
    cli.main()
    assert "study pilot: INTERIM, 4 of its 9 runs finished" in capsys.readouterr().out.replace("\n", " ")
    for name in ("table1", "appendix", "runs", "stats"):
        assert "(study pilot: INTERIM, 4 of its 9 runs finished)" in (tmp_path / "rep" / f"{name}.md").read_text(), name


def test_a_run_owned_by_another_sweep_does_not_hold_up_the_next_grid(monkeypatch, tmp_path):
    """Two sweeps share a study: the one that finds a run of grid 1 owned by the other goes on with
    grid 2 first, then waits for that run and takes it over when its owner dies."""
    import json
    import subprocess

    from mbabench.sweep import run_grids
    from mbabench.sweep import state as S

    fake_trainer.importable_in_workers(monkeypatch)
    monkeypatch.setattr("mbabench.sweep.ensure_demos", lambda *a, **k: None)  # the fake trainer reads no demos
    _write(tmp_path, STUDY.format(out=tmp_path / "s"))
    grids = load_study(str(tmp_path / "studies" / "pilot.yaml")).plans(seeds="1", policies="dp3,dp")
    (g1, _), (g2, _) = grids  # grid 1: reach, push (dp3, seed 1); grid 2: reach (dp, seed 1)
    owned = g1.runs[0]
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])  # the other sweep
    S.mark_running(g1.folder(owned), other.pid)
    import mbabench.sweep

    real_run_sweep, calls = mbabench.sweep.run_sweep, []

    def run_sweep(plan, **kwargs):  # the other sweep dies once grids 1 and 2 have had their first pass
        if len(calls) == 2:
            other.kill()
            other.wait()
        calls.append(plan)
        return real_run_sweep(plan, **kwargs)

    monkeypatch.setattr(mbabench.sweep, "run_sweep", run_sweep)
    try:
        outcome = run_grids(grids, demos=Path("unused"), generate=False, trainer=fake_trainer.TRAINER, console=QUIET,
                            retries=0)
    finally:
        other.kill()
        other.wait()
    assert outcome.ok and len(outcome.ran) == 3 and not outcome.busy

    def finished(key, plan):
        return json.loads((plan.folder(key) / "sweep_state.json").read_text())["finished_at"]

    # grid 2's run was done before the run the other sweep held was taken over and finished
    assert finished(g2.runs[0], g2) < finished(owned, g1)
    assert S.read_state(g1.folder(owned)).attempts == 2  # the dead owner's attempt, then ours


def test_study_files_may_use_yaml_merge_keys_but_not_give_a_key_twice():
    import yaml

    from mbabench.io import load_yaml

    doc = load_yaml("base: &b {tasks: [metaworld/reach], seeds: [0]}\ngrid:\n  <<: *b\n  seeds: [1]\n")
    assert doc["grid"] == {"tasks": ["metaworld/reach"], "seeds": [1]}

    with pytest.raises(yaml.YAMLError, match="key 'seeds' given twice"):
        load_yaml("grid:\n  seeds: [0]\n  seeds: [1]\n")
