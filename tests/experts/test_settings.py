"""The learned experts' settings (`--set ppo.*` / `--set vrl3.*`): today's profiles unchanged, every field
checked, the CLI's values reaching the trainer, bad ones refused in one line with nothing written, the
settings recorded beside the checkpoint and a resume under other settings refused."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from pathlib import Path

import pytest
from cli_main import assert_one_line_error, run_main

from mbabench.errors import MbabenchError
from mbabench.experts import ppo_config
from mbabench.experts.settings import RECORD, read_settings, resolve_settings
from mbabench.experts.vrl3 import config as vrl3_config
from mbabench.tasks import get_task

LAPTOP, DOOR = get_task("dexart/laptop"), get_task("adroit/door")
CONFIGS = {"ppo": (LAPTOP, ppo_config), "vrl3": (DOOR, vrl3_config)}


@pytest.mark.parametrize("kind", CONFIGS)
def test_without_set_every_profile_resolves_to_the_settings_of_0_2_0(kind):
    """expert_profiles.json holds the PPO and VRL3 profiles as 0.2.0 defined them (VRL3's then `name` field left
    out): resolving a profile with no `--set` gives exactly those numbers."""
    spec, module = CONFIGS[kind]
    before = json.loads((Path(__file__).parent / "expert_profiles.json").read_text())[kind]
    assert set(before) == set(module.PROFILES) == {"paper", "cpu", "smoke"}
    for name, fields in before.items():
        settings = resolve_settings(spec, name)
        assert (settings.kind, settings.profile) == (kind, name)
        now = json.loads(json.dumps(dataclasses.asdict(settings.config)))
        assert {k: v for k, v in now.items() if k != "snapshots"} == fields, name
        assert now.get("snapshots", False) is False  # the one field added since: off, as without --snapshots


@pytest.mark.parametrize("kind", CONFIGS)
def test_every_numeric_field_has_a_range(kind):
    _, module = CONFIGS[kind]
    (cls,) = module.RANGES
    hints = typing.get_type_hints(cls)
    numeric = [f.name for f in dataclasses.fields(cls)
               if {a for a in typing.get_args(hints[f.name]) or (hints[f.name],)} & {int, float}]
    assert numeric and not [n for n in numeric if n not in module.RANGES[cls]]
    assert module.FREE_ON_RESUME <= {f.name for f in dataclasses.fields(cls)}


def test_overrides_are_parsed_and_checked_by_field():
    s = resolve_settings(LAPTOP, "cpu", {"ppo.warm_start_dagger_rounds": "6", "ppo.net_arch": "64,64",
                                         "ppo.normalize": "false"})
    assert (s.config.warm_start_dagger_rounds, s.config.net_arch, s.config.normalize) == (6, (64, 64), False)
    assert s.config.warm_start_episodes == 50  # the rest stays the cpu profile's
    assert resolve_settings(LAPTOP, "cpu", {"ppo.net_arch": ""}).config.net_arch == ()  # a linear policy, as SB3 allows
    with pytest.raises(MbabenchError, match=r"vrl3.frames \(or --frames\): a setting of the VRL3 \(Adroit\) expert; "
                                            r"dexart/laptop trains the PPO \(DexArt\) expert, whose settings are ppo.FIELD"):
        resolve_settings(LAPTOP, "cpu", {"vrl3.frames": "10"})
    with pytest.raises(MbabenchError, match="whose settings are vrl3.FIELD"):
        resolve_settings(DOOR, "cpu", {"ppo.warm_start_dagger_rounds": "6"})
    with pytest.raises(MbabenchError, match="is scripted and needs no training"):
        resolve_settings(get_task("metaworld/reach"), "cpu")


def _captured_settings(monkeypatch, capsys, tmp_path, kind: str, *args: str):
    """Run `train-expert ARGS` with the trainer of `kind` replaced by one that records what it was given."""
    got = {}

    def trainer(spec, out, settings, device="auto", resume=True, demos=None, seed=0, console=None):
        got.update(settings=settings, out=out)
        return Path(out) / "checkpoint"

    monkeypatch.setattr(f"mbabench.experts.{kind}.train", trainer)
    code, err = run_main(monkeypatch, capsys, "train-expert", *args, "--out", tmp_path)
    assert code == 0, err
    return got["settings"]


def test_set_and_the_shorthand_flags_reach_the_trainer(monkeypatch, capsys, tmp_path):
    s = _captured_settings(monkeypatch, capsys, tmp_path, "ppo", "--task", "dexart/laptop",
                           "--set", "ppo.warm_start_dagger_rounds=6", "--timesteps", "4096", "--warm-start", "7")
    assert (s.kind, s.profile) == ("ppo", "cpu")
    assert dataclasses.replace(s.config, warm_start_dagger_rounds=3, total_timesteps=2_000_000, warm_start_episodes=50) \
        == ppo_config.PROFILES["cpu"]
    assert (s.config.warm_start_dagger_rounds, s.config.total_timesteps, s.config.warm_start_episodes) == (6, 4096, 7)
    s = _captured_settings(monkeypatch, capsys, tmp_path, "vrl3", "--task", "adroit/door", "--profile", "smoke",
                           "--set", "vrl3.stage2_updates=7", "--frames", "80", "--eval-every", "40", "--snapshots",
                           "--stage2-bc-weight", "2.5")
    c = s.config
    assert (c.stage2_updates, c.frames, c.eval_every_frames, c.snapshots, c.stage2_bc_weight) == (7, 80, 40, True, 2.5)
    assert c.hidden_dim == vrl3_config.PROFILES["smoke"].hidden_dim


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize("args, message", [
    (("--task", "dexart/laptop", "--set", "ppo.learning_rate=-1"), "ppo.learning_rate must be a finite number > 0, got -1"),
    (("--task", "dexart/laptop", "--set", "ppo.bogus=1"), "override ppo.bogus: unknown field 'bogus'"),
    (("--task", "dexart/laptop", "--set", "vrl3.frames=10"), "whose settings are ppo.FIELD"),
    (("--task", "adroit/door", "--set", "vrl3.nstep=0"), "vrl3.nstep must be an integer >= 1, got 0"),
    (("--task", "adroit/door", "--set", "vrl3.snapshots=maybe"), "override vrl3.snapshots='maybe': expected bool"),
    (("--task", "adroit/door", "--set", "ppo.n_envs=2"), "whose settings are vrl3.FIELD"),
    (("--task", "adroit/door", "--set", "vrl3=2"), "--set vrl3: adroit/door trains the VRL3 (Adroit) expert"),
], ids=["ppo-value", "ppo-field", "ppo-suite", "vrl3-value", "vrl3-type", "vrl3-suite", "vrl3-whole"])
def test_a_bad_set_is_one_line_exit_2_and_changes_nothing(args, message, monkeypatch, capsys, tmp_path):
    (tmp_path / "dexart" / "laptop").mkdir(parents=True)
    (tmp_path / "dexart" / "laptop" / RECORD).write_text("{}")
    before = _tree(tmp_path)
    monkeypatch.setattr("mbabench.experts.ppo.train", lambda *a, **k: pytest.fail("trained"))
    monkeypatch.setattr("mbabench.experts.vrl3.train", lambda *a, **k: pytest.fail("trained"))
    code, err = run_main(monkeypatch, capsys, "train-expert", *args, "--out", tmp_path)
    assert_one_line_error(code, err, message)
    assert _tree(tmp_path) == before


@pytest.mark.skipif(not all(__import__("importlib").util.find_spec(m) for m in ("stable_baselines3", "sapien")),
                    reason="needs the dexart extra")
def test_the_settings_are_recorded_and_a_resume_under_other_settings_is_refused(monkeypatch, capsys, tmp_path):
    from mbabench.experts import ppo

    base = ("train-expert", "--task", "dexart/laptop", "--profile", "smoke", "--out", tmp_path, "--device", "cpu")
    code, err = run_main(monkeypatch, capsys, *base, "--timesteps", "128", "--set", "ppo.net_arch=16,16")
    assert code == 0, err
    folder = tmp_path / "dexart" / "laptop"
    record = read_settings(folder)
    assert record == {"format": 1, "task": "dexart/laptop", "expert": "ppo", "profile": "smoke",
                      "ppo": json.loads(json.dumps(dataclasses.asdict(dataclasses.replace(
                          ppo_config.PROFILES["smoke"], total_timesteps=128, net_arch=(16, 16)))))}
    before = _tree(tmp_path)
    code, err = run_main(monkeypatch, capsys, *base, "--timesteps", "256", "--set", "ppo.net_arch=16,16",
                         "--set", "ppo.learning_rate=0.001")
    assert_one_line_error(code, err, f"{folder / ppo.CHECKPOINT} was trained with other settings "
                                     "(ppo.learning_rate: 0.0003 -> 0.001); resume with the settings it was trained "
                                     f"with (its folder's {RECORD}) or start over with --no-resume --overwrite")
    code, err = run_main(monkeypatch, capsys, *base, "--timesteps", "256")  # net_arch left out: other settings too
    assert_one_line_error(code, err, "(ppo.net_arch: [16, 16] -> [32, 32])")
    assert _tree(tmp_path) == before
    # a longer budget is no other run: it continues, and the record says so
    code, err = run_main(monkeypatch, capsys, *base, "--timesteps", "256", "--set", "ppo.net_arch=16,16")
    assert code == 0, err
    assert read_settings(folder)["ppo"]["total_timesteps"] == 256
    assert ppo.training_log(folder).timesteps.tolist() == [128, 256]


def test_a_fields_set_wins_over_its_shorthand_flag(monkeypatch, capsys, tmp_path):
    s = _captured_settings(monkeypatch, capsys, tmp_path, "ppo", "--task", "dexart/laptop", "--timesteps", "100",
                           "--set", "ppo.total_timesteps=200")
    assert s.config.total_timesteps == 200
