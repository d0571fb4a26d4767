"""The sweep and report verbs: bad inputs are one line and exit code 2."""

import sys

import pytest

from mbabench import cli


def _main(monkeypatch, capsys, *args):
    monkeypatch.setattr(sys, "argv", ["mbabench", *args])
    with pytest.raises(SystemExit) as e:
        cli.main()
    err = capsys.readouterr().err.strip()
    return e.value.code, err


@pytest.mark.parametrize("args, message", [
    (["sweep", "--suite", "metaworld", "--policies", "dp4", "--dry-run"], "unknown policy 'dp4'"),
    (["sweep", "--policies", "dp3", "--dry-run"], "give --suite"),
    (["sweep", "--tasks", "metaworld/reach", "--seeds", "x", "--dry-run"], "bad seed 'x'"),
    (["sweep", "--tasks", "metaworld/reach", "--set", "training.nope=1", "--dry-run"], "unknown field 'nope'"),
    (["sweep", "--tasks", "metaworld/reach", "--executor", "kubernetes"], "unknown executor 'kubernetes'"),
    (["report", "--results", "/nonexistent/results"], "results folder not found"),
    (["report", "--paper-only", "--format", "pdf"], "unknown format 'pdf'"),
    # a stray comma is no list, never "everything" (684 runs)
    (["sweep", "--suite", ",", "--dry-run"], "empty list ','"),
    (["sweep", "--tasks", "metaworld/reach", "--policies", ",", "--dry-run"], "empty list ','"),
    (["tasks", "--suite", ","], "empty list ','"),
    # a dry run checks the options the real sweep would refuse
    (["sweep", "--tasks", "metaworld/reach", "--workers", "0", "--dry-run"], "--workers must be at least 1"),
    (["sweep", "--tasks", "metaworld/reach", "--executor", "kubernetes", "--dry-run"], "unknown executor 'kubernetes'"),
    (["sweep", "--tasks", "metaworld/reach", "--device", "tpu", "--dry-run"], "unknown device 'tpu'"),
    (["sweep", "--tasks", "metaworld/reach", "--device", "cuda", "--dry-run"], "CUDA is not available"),
    (["sweep", "--tasks", "metaworld/reach", "--gpus-per-run", "2", "--dry-run"], "--gpus-per-run must be between 0 and 1"),
    (["report", "--paper-only", "--no-paper"], "--paper-only renders the paper's numbers alone"),
    (["generate-demos", "--tasks", "metaworld/reach", "--expert", "bogus"], "neither an expert kind"),
    (["bench", "policy", "--config", "smoke", "--batch", "-1", "--device", "cpu"], "--batch must be at least 1"),
    (["bench", "eval", "--run", ".", "--episodes", "0"], "--episodes must be at least 1"),
    # usage errors too: one line that points at the verb's --help, not click's usage block
    (["eval", "--run", "x", "--episodes", "abc"], "Invalid value for '--episodes'"),
    (["train", "--policy", "dp3"], "Missing option '--task'. (`mbabench train --help` lists the options)"),
    (["nosuchverb"], "No such command 'nosuchverb'. (`mbabench --help` lists the verbs)"),
])
def test_bad_inputs_are_one_line_and_exit_2(monkeypatch, capsys, tmp_path, args, message):
    import torch

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # the same answers on a GPU machine
    code, err = _main(monkeypatch, capsys, *args)
    assert code == 2 and message in err and len(err.splitlines()) == 1, err


def test_missing_demos_name_the_command(monkeypatch, capsys, tmp_path):
    code, err = _main(monkeypatch, capsys, "sweep", "--tasks", "metaworld/reach", "--policies", "dp3", "--seeds", "0",
                      "--no-generate", "--demos", str(tmp_path / "data"), "--out", str(tmp_path / "results"))
    assert code == 2
    assert f"mbabench generate-demos --tasks metaworld/reach --out {tmp_path / 'data'}" in err.replace("\n", "")


def test_dry_run_runs_nothing(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(sys, "argv", ["mbabench", "sweep", "--suite", "metaworld", "--group", "very_hard", "--policies",
                                      "dp3,dp3_mba", "--seeds", "0", "--dry-run", "--out", str(tmp_path / "r")])
    cli.main()
    out = capsys.readouterr().out
    assert "10 runs planned, 10 to do" in out and "time estimate: unknown" in out
    assert not (tmp_path / "r").exists()
