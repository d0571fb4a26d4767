"""The sweep worker's entry point (`python -m mbabench.sweep '<job>'`): what a driver did not write is a
one-line error and exit 2, never a traceback (a user who copies a job line from a log gets told what it is)."""

from __future__ import annotations

import pytest

from mbabench.sweep import worker


@pytest.mark.parametrize("argv, says", [
    (["{}"], "missing 6 required"),
    (["[1, 2]"], "a JSON list, not an object"),
    (['{"task": '], "not a sweep job"),
    (['{"task": "metaworld/reach", "colour": 1}'], "colour"),
    ([], "usage: python -m mbabench.sweep"),
])
def test_a_malformed_job_is_a_one_line_error(argv, says, capsys, monkeypatch):
    monkeypatch.setattr(worker.preemption, "listen", lambda **kw: None)  # no signal handler in the test process
    assert worker.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and says in err and "\n" not in err and "Traceback" not in err


def test_a_driver_written_job_round_trips():
    job = worker.Job(task="metaworld/reach", policy="dp3", seed=1, profile="smoke", out="runs", demos="data")
    assert worker.Job.from_json(job.to_json()) == job
