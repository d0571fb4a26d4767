"""Plan expansion, filters and the --dry-run estimate."""

import pytest

from mbabench.errors import MbabenchError
from mbabench.results import RunKey, RunResult
from mbabench.sweep.plan import estimate, make_plan, parse_seeds


def test_grid_expands_in_stable_order_with_key_named_folders(tmp_path):
    plan = make_plan(suite="metaworld", group="very_hard", policies="dp3,dp3_mba", seeds="0-2", out=tmp_path)
    assert len(plan) == 5 * 2 * 3
    assert [t.id for t in plan.tasks] == ["metaworld/disassemble", "metaworld/pick-place-wall", "metaworld/shelf-place",
                                          "metaworld/stick-pull", "metaworld/stick-push"]
    assert plan.runs[:3] == tuple(RunKey("metaworld/disassemble", "dp3", "smoke", s) for s in (0, 1, 2))
    assert plan.runs[3] == RunKey("metaworld/disassemble", "dp3_mba", "smoke", 0)
    assert len(set(plan.runs)) == len(plan)
    assert plan.folder(plan.runs[0]) == tmp_path / "metaworld" / "disassemble" / "dp3" / "smoke" / "seed0"


def test_filters_combine():
    assert len(make_plan(suite="all", policies="all", seeds="0,1,2")) == 57 * 4 * 3  # the paper's 684 runs
    assert [k.policy for k in make_plan(tasks="metaworld/reach", policies="dp3,all", seeds="0").runs] == ["dp3", "dp", "dp_mba", "dp3_mba"]
    assert len(make_plan(suite="adroit,dexart", policies="dp", seeds="0")) == 7
    plan = make_plan(tasks="metaworld/reach,adroit/door", group="adroit", policies="dp_mba", seeds="3")
    assert plan.runs == (RunKey("adroit/door", "dp_mba", "smoke", 3),)
    assert parse_seeds("2,0,2") == [2, 0]


@pytest.mark.parametrize("kwargs, message", [
    (dict(suite="metaworld", policies="dp4"), "unknown policy 'dp4'"),
    (dict(suite="metaworld", seeds="a"), "bad seed"),
    (dict(suite="metaworld", seeds="-1"), "bad seed"),
    (dict(suite="metaworld", profile="huge"), "unknown profile 'huge'"),
    (dict(suite="metaworld", group="impossible"), "unknown group"),
    (dict(policies="dp3"), "give --suite"),
    (dict(tasks="metaworld/nope"), "unknown task"),
])
def test_bad_filters_are_one_line_errors(kwargs, message):
    with pytest.raises(MbabenchError, match=message) as e:
        make_plan(**kwargs)
    assert "\n" not in str(e.value)


def test_estimate_is_measured_from_finished_runs(tmp_path):
    plan = make_plan(tasks="metaworld/reach,metaworld/push", policies="dp3,dp3_mba", seeds="0", out=tmp_path)
    assert estimate(plan).wall_seconds is None  # nothing to measure from: no invented number
    done = plan.runs[0]  # reach/dp3: 100 s; reach/dp3_mba: 300 s
    for key, wall, hw in ((done, 100.0, "cpu, 1 thread"), (plan.runs[1], 300.0, "")):
        RunResult(key.task, key.policy, key.profile, key.seed, .5, .5, .5, 0, 1, 1, wall, "t", 1, hw).write(plan.folder(key))
    est = estimate(plan, workers=2)
    assert est.basis.endswith("on cpu, 1 thread; not recorded")  # what the measured runs ran on
    assert est.runs_todo == 2  # push/dp3 (100 s, same suite+policy) and push/dp3_mba (300 s)
    assert est.seconds_per_run == pytest.approx(200.0)
    assert est.wall_seconds == pytest.approx(200.0)  # two runs side by side on 2 workers
    assert estimate(plan, workers=1).wall_seconds == pytest.approx(400.0)
