"""Plug-in policies: entry points and package.module:NAME references, their profile sections, their +MBA
variants, and the one-line refusals of a plug-in that fails to import, breaks the contract or takes a name."""

from __future__ import annotations

import types

import pytest

from mbabench.errors import MbabenchError
import mbabench.policies.registry as reg_mod
from mbabench.policies import build_policy, get_registry, reset_registry, resolve_policy
from mbabench.profiles import profile_from_dict, profile_to_dict, resolve_profile, stored_profile_differences

A, S = 4, 9


class FakeEntryPoint:
    """What importlib.metadata gives the registry: a name, a distribution, and load()."""

    def __init__(self, name: str, attr: str, package: str = "toy-plugins", error: Exception | None = None):
        self.name, self.value, self.error = name, f"toy_plugins:{attr}", error
        self.dist = types.SimpleNamespace(name=package, version="0.3.1")
        self.attr = attr

    def load(self):
        if self.error is not None:
            raise self.error
        import toy_plugins

        return getattr(toy_plugins, self.attr)


@pytest.fixture
def plugins(monkeypatch):
    """Install the given fake entry points for the test (a fresh registry before and after)."""
    monkeypatch.setenv(reg_mod.REFERENCES_ENV, "")

    real = reg_mod.importlib.metadata.entry_points

    def install(*eps):
        monkeypatch.setattr(reg_mod.importlib.metadata, "entry_points",
                            lambda **kw: list(eps) if kw.get("group") == reg_mod.ENTRY_POINT_GROUP else real(**kw))
        reset_registry()
        return get_registry()

    yield install
    reset_registry()


def test_an_installed_plugin_gets_its_variant_section_and_origin(plugins):
    reg = plugins(FakeEntryPoint("toy", "TOY"))
    assert list(reg.specs) == ["dp", "dp_mba", "dp3", "dp3_mba", "toy", "toy_mba"]
    toy = resolve_policy("toy_mba")
    assert toy.object_motion and toy.host == "toy" and toy.origin() == {"package": "toy-plugins", "version": "0.3.1",
                                                                       "reference": "toy_plugins:TOY"}
    smoke = resolve_profile("smoke", {"toy.width": "7"})
    assert smoke.toy.width == 7 and resolve_profile("smoke").toy.width == 2 and resolve_profile("cpu").toy.width == 4
    with pytest.raises(MbabenchError, match="toy.width must be >= 1"):
        resolve_profile("smoke", {"toy.width": "0"})
    with pytest.raises(MbabenchError, match="unknown field 'depth'"):
        resolve_profile("smoke", {"toy.depth": "3"})
    assert profile_from_dict(profile_to_dict(smoke)) == smoke
    # both fusions around the plug-in's host: the paper fusion widens the action head's condition by 32
    paper = build_policy("toy_mba", A, S, resolve_profile("smoke"))
    official = build_policy("toy_mba", A, S, resolve_profile("smoke", {"mba.fusion": "official"}))
    host = build_policy("toy", A, S, resolve_profile("smoke"))
    assert paper.host.action_head.cond_dim == host.obs_feature_dim + 32
    assert official.host.action_head.cond_dim == host.obs_feature_dim


def test_a_builtin_run_folder_resumes_whether_or_not_a_plugin_is_installed(plugins, tmp_path):
    """config.json of a built-in run lacks a plug-in's section, or has one of a plug-in since removed:
    neither is a difference, so `train` resumes it."""
    from mbabench.io import write_json

    plugins()
    without = resolve_profile("cpu")
    write_json(tmp_path / "config.json", {"profile": profile_to_dict(without)})
    plugins(FakeEntryPoint("toy", "TOY"))
    assert stored_profile_differences(tmp_path, resolve_profile("cpu")) == []
    write_json(tmp_path / "config.json", {"profile": profile_to_dict(resolve_profile("cpu"))})
    plugins()
    assert stored_profile_differences(tmp_path, resolve_profile("cpu")) == []
    assert stored_profile_differences(tmp_path, resolve_profile("cpu", {"training.lr": "1e-3"})) != []


def test_a_plugin_setting_does_not_make_other_policies_runs_other_settings(plugins, tmp_path):
    from mbabench.io import write_json

    plugins(FakeEntryPoint("toy", "TOY"))
    for policy, differs in (("dp3", False), ("toy", True), ("toy_mba", True)):
        write_json(tmp_path / "config.json", {"policy": policy, "profile": profile_to_dict(resolve_profile("smoke"))})
        found = stored_profile_differences(tmp_path, resolve_profile("smoke", {"toy.width": "9"}))
        assert found == (["toy.width: 2 -> 9"] if differs else []), policy


def test_a_run_made_by_another_plugin_of_the_same_name_is_not_continued(plugins, tmp_path):
    """One package uninstalled, another registering the same name installed: the old run folder is the old
    code's, so resuming or counting it as done is refused; a new version of the same code continues it."""
    from mbabench import constants as C
    from mbabench.io import write_json

    plugins(FakeEntryPoint("toy", "TOY"))
    smoke = profile_to_dict(resolve_profile("smoke"))
    for reference, version, found in (("other_pkg:TOY", "0.3.1", ["policy toy_mba: 'other_pkg:TOY' -> 'toy_plugins:TOY'"]),
                                      ("toy_plugins:TOY", "0.1.0", [])):
        write_json(tmp_path / "config.json", {"policy": "toy_mba", "profile": smoke,
                                              C.RUN_PLUGIN: {"package": "p", "version": version, "reference": reference}})
        assert stored_profile_differences(tmp_path, resolve_profile("smoke")) == found


def test_builtins_are_built_as_before_with_a_plugin_installed(plugins):
    import torch

    sizes = {}
    for installed in ((), (FakeEntryPoint("toy", "TOY"),)):
        plugins(*installed)
        torch.manual_seed(0)
        p = build_policy("dp3_mba", A, S, resolve_profile("smoke"))
        sizes[len(installed)] = [v.clone() for v in p.state_dict().values()]
    assert all(torch.equal(a, b) for a, b in zip(sizes[0], sizes[1]))


@pytest.mark.parametrize("attr, message", [
    ("CLASH", "policy plug-in 'dp3' from package toy-plugins: the name is taken by the built-in policy 'dp3'"),
    ("CLASH_VARIANT", "'toy_mba' from package toy-plugins: names ending in _mba are the automatic"),
    ("CLASH_SECTION", "'training' from package toy-plugins: 'training' is a profile section"),
    ("NOT_A_SPEC", "from package toy-plugins: is a dict, not a mbabench.policies.PolicySpec"),
])
def test_a_plugin_that_takes_a_name_or_is_no_spec_is_refused_naming_its_package(plugins, attr, message):
    name = {"CLASH": "dp3", "CLASH_VARIANT": "toy_mba", "CLASH_SECTION": "training", "NOT_A_SPEC": "dict"}[attr]
    reg = plugins(FakeEntryPoint(name, attr))
    assert message in reg.failures[name] and "\n" not in reg.failures[name]
    assert resolve_policy("dp3").builtin  # the built-ins are untouched
    with pytest.raises(MbabenchError, match="^policy plug-in .* from package toy.plugins"):
        resolve_policy(name) if name != "dp3" else build_policy("toy_plugins:CLASH", A, S, resolve_profile("smoke"))


def test_a_name_two_installed_packages_offer_is_refused_naming_both(plugins):
    """Which of the two loaded first is entry-point order, not the user's choice: neither is used."""
    plugins(FakeEntryPoint("toy", "TOY", package="pkg-a"), FakeEntryPoint("toy", "TOY_AGAIN", package="pkg-b"))
    for name in ("toy", "toy_mba"):
        with pytest.raises(MbabenchError, match=rf"^policy {name!r} is ambiguous: package pkg-a registers it, but policy "
                                                r"plug-in 'toy' from package pkg-b: the name is taken by package pkg-a"):
            resolve_policy(name)
    assert build_policy("dp3", A, S, resolve_profile("smoke")) is not None


@pytest.mark.parametrize("error", [SystemExit(2), ImportError("No module named 'torchx'")])
def test_a_plugin_that_exits_or_fails_while_importing_stops_only_what_names_it(plugins, error):
    """SystemExit: research code that parses sys.argv at import (argparse) would otherwise end every command."""
    reg = plugins(FakeEntryPoint("broken", "TOY", package="broken-pkg", error=error))
    with pytest.raises(MbabenchError, match=rf"^policy plug-in 'broken' from package broken-pkg failed to import "
                                            rf"\({type(error).__name__}: "):
        resolve_policy("broken")
    assert "broken" in reg.failures and build_policy("dp3", A, S, resolve_profile("smoke")) is not None


def test_the_variant_of_a_policy_that_is_no_mba_host_says_so(plugins):
    plugins(FakeEntryPoint("nohost", "NO_HOST"))
    with pytest.raises(MbabenchError, match=r"^policy 'nohost_mba': 'nohost' from package toy-plugins is not an MBA host"):
        resolve_policy("nohost_mba")
    with pytest.raises(MbabenchError, match="unknown policy 'nohost2'"):
        resolve_policy("nohost2")


def test_a_plugin_named_all_is_refused(plugins):
    plugins(FakeEntryPoint("all", "ALL"))
    with pytest.raises(MbabenchError, match="'all' means every built-in policy"):
        resolve_policy("all")


def test_a_plugin_that_fails_to_import_stops_only_what_names_it(plugins):
    reg = plugins(FakeEntryPoint("broken", "TOY", package="broken-pkg", error=ImportError("No module named 'torchx'")),
                  FakeEntryPoint("toy", "TOY"))
    with pytest.raises(MbabenchError, match=r"^policy plug-in 'broken' from package broken-pkg failed to import "
                                            r"\(ImportError: No module named 'torchx'\)"):
        resolve_policy("broken_mba")
    assert "toy" in reg.specs and build_policy("dp3", A, S, resolve_profile("smoke")) is not None


@pytest.mark.parametrize("attr, why", [("WRONG_CHUNK", r"predict_action's 'action' is \(2, 7, 4\), expected \(2, 8, 4\)"),
                                       ("NO_ACTION_LOSS", "compute_loss must return a dict with 'loss' and 'loss_action'")])
def test_a_plugin_that_breaks_the_contract_is_refused_on_build(plugins, attr, why):
    name = attr.lower().replace("_", "")
    plugins(FakeEntryPoint(name, attr))
    with pytest.raises(MbabenchError, match=f"policy plug-in '{name}' from package toy-plugins does not honour the "
                                            f"policy contract.*{why}"):
        build_policy(name, A, S, resolve_profile("smoke"))


def test_the_contract_check_feeds_the_tasks_point_count_and_names_the_method_that_broke(plugins):
    """A policy made for DexArt's 1024-point clouds passes for a DexArt task, and is refused for 512 points
    with the method that raised (the check used to feed 64 points to every task)."""
    from mbabench.policies import build_task_policy
    from mbabench.tasks import get_task

    plugins(FakeEntryPoint("fixedpoints", "FIXED_POINTS"))
    with pytest.raises(MbabenchError, match=r"contract.*: compute_loss raised RuntimeError on a 2-window batch of "
                                            r"512-point clouds: built for 1024 points, got 512"):
        build_task_policy("fixedpoints", get_task("metaworld/reach"), resolve_profile("smoke"))
    assert get_task("dexart/laptop").num_points == 1024
    assert build_policy("fixedpoints", A, S, resolve_profile("smoke"), num_points=1024) is not None
    # a DexArt run evaluated on 512-point clouds (--set eval.num_points=512) meets both counts: refused
    with pytest.raises(MbabenchError, match="batch of 512-point clouds: built for 1024 points"):
        build_task_policy("fixedpoints", get_task("dexart/laptop"), resolve_profile("smoke", {"eval.num_points": "512"}))


def test_the_contract_check_leaves_the_rng_and_the_built_policy_alone(plugins):
    """A run of a plug-in trains the same policy, on the same random streams, as if nothing were checked."""
    import numpy as np
    import torch

    plugins(FakeEntryPoint("toy", "TOY"))
    weights = []
    for _ in range(2):
        torch.manual_seed(3)
        np.random.seed(3)
        p = build_policy("toy", A, S, resolve_profile("smoke"))  # checked the first time only
        weights.append((torch.cat([v.flatten() for v in p.state_dict().values()]), torch.rand(1), np.random.rand()))
    assert torch.equal(weights[0][0], weights[1][0]) and weights[0][1:] == weights[1][1:]


def test_a_module_reference_registers_the_policy_and_its_variant(plugins, monkeypatch):
    plugins()
    assert resolve_policy("toy_plugins:TOY").name == "toy"
    assert resolve_policy("toy_plugins:TOY_mba").name == "toy_mba"
    assert "toy_plugins:TOY" in reg_mod.os.environ[reg_mod.REFERENCES_ENV]  # a sweep's worker processes load it too
    with pytest.raises(MbabenchError, match=r"^policy reference 'no_such_module:X' \(package no_such_module\) failed to import"):
        resolve_policy("no_such_module:X")
    with pytest.raises(MbabenchError, match="expected package.module:NAME"):
        resolve_policy("toy_plugins:")


def test_mba_refuses_a_host_without_the_interface():
    from mbabench.policies.mba import MotionBeforeAction

    with pytest.raises(MbabenchError, match="MBA cannot wrap object: it has no obs_keys, horizon"):
        MotionBeforeAction(object())


def test_cli_refuses_a_broken_plugin_in_one_line_and_lists_the_others(plugins, tmp_path, monkeypatch, capsys):
    import sys

    from typer.testing import CliRunner

    from mbabench import cli

    plugins(FakeEntryPoint("broken", "TOY", package="broken-pkg", error=RuntimeError("boom")), FakeEntryPoint("toy", "TOY"))
    monkeypatch.setattr(sys, "argv", ["mbabench", "train", "--task", "metaworld/drawer-open", "--policy", "broken",
                                      "--profile", "smoke", "--out", str(tmp_path / "runs"), "--demos", str(tmp_path / "data")])
    with pytest.raises(SystemExit) as e:
        cli.main()
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "broken-pkg failed to import (RuntimeError: boom)" in err
    assert not (tmp_path / "runs").exists()
    res = CliRunner().invoke(cli.app, ["policies", "--profile", "smoke"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "toy_mba" in res.output and "toy-plugins" in res.output and "refused: policy plug-in 'broken'" in res.output


@pytest.mark.parametrize("text, message", [("dp3", "expected BASE:OTHER"), ("dp3:", "expected BASE:OTHER"),
                                           ("dp3:dp3", "paired with itself"), ("a:b:c", "expected BASE:OTHER")])
def test_report_pairs_are_refused_when_malformed(text, message):
    from mbabench.report import parse_pairs

    with pytest.raises(MbabenchError, match=message):
        parse_pairs(text)
    assert parse_pairs("dp3:flow, flow:flow_mba,dp3:flow") == [("dp3", "flow"), ("flow", "flow_mba")]


def test_default_pairs_pair_every_base_with_its_variant_builtins_first():
    from mbabench.report.paired import default_pairs

    assert default_pairs(["flow_mba", "dp", "flow", "dp3_mba", "dp3", "dp_mba", "solo"]) == [
        ("dp3", "dp3_mba"), ("dp", "dp_mba"), ("flow", "flow_mba")]


def test_a_sweep_refuses_a_plugin_that_breaks_the_contract_before_any_run(plugins, tmp_path):
    """Not after the built-ins' runs have trained, and not once per retry: before anything is written,
    by the dry run too."""
    from mbabench.sweep import dry_run, make_plan, run_sweep

    plugins(FakeEntryPoint("wrongchunk", "WRONG_CHUNK"))
    out = tmp_path / "runs"
    plan = make_plan(tasks="metaworld/reach", policies="dp3,wrongchunk", seeds="0", profile="smoke", out=out)
    why = r"policy plug-in 'wrongchunk' .* contract.*predict_action's 'action' is \(2, 7, 4\)"
    with pytest.raises(MbabenchError, match=why):
        dry_run([(plan, None)], tmp_path / "data", 1)
    with pytest.raises(MbabenchError, match=why):
        run_sweep(plan, demos=tmp_path / "data")
    assert not out.exists() and not (tmp_path / "data").exists()


def test_an_exception_in_a_plugin_while_training_names_the_run_and_the_plugin(plugins, tmp_path, toy_demos):
    """The traceback's last line is the plug-in's own error: a note under it says which run it ended
    and whose code ran (a sweep's worker.log otherwise names neither)."""
    from mbabench.train import train_run

    plugins(FakeEntryPoint("failing", "FAILS_IN_TRAINING"))
    with pytest.raises(RuntimeError, match="shape mismatch in my_layer") as error:
        train_run("metaworld/drawer-open", "failing", 0, "smoke", out=tmp_path / "runs", demos=toy_demos, device="cpu",
                  progress=False, overrides={"eval.episodes": "1", "eval.max_steps": "8"})
    (note,) = error.value.__notes__
    folder = tmp_path / "runs" / "metaworld" / "drawer-open" / "failing" / "smoke" / "seed0"
    assert note == (f"mbabench: training {folder} failed (policy failing: plug-in toy_plugins:FAILS_IN_TRAINING from "
                    "toy-plugins 0.3.1); no checkpoint was written yet")  # it broke on the first batch


def test_the_summary_says_which_plugin_made_a_run_and_a_builtin_none(plugins, tmp_path, toy_demos):
    """A plug-in's package, version and reference reach summary.parquet, so two versions of one policy can
    be told apart in a report without opening each run's config.json."""
    from mbabench.report.aggregation import summarize
    from mbabench.train import train_run

    plugins(FakeEntryPoint("toy", "TOY"))
    fast = {"training.num_epochs": "1", "eval.episodes": "1", "eval.max_steps": "8"}
    for policy in ("toy", "dp3"):
        train_run("metaworld/drawer-open", policy, 0, "smoke", out=tmp_path / "runs", demos=toy_demos, device="cpu",
                  progress=False, overrides=fast)
    summary = summarize(tmp_path / "runs").set_index("policy")
    assert summary.loc["toy", "policy_source"] == "toy-plugins 0.3.1 (toy_plugins:TOY)"
    assert summary.loc["dp3", "policy_source"] == ""
