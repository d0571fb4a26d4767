"""Profiles: typed overrides, round trip through config.json, one-line errors."""

import json

import pytest

from mbabench.errors import MbabenchError
from mbabench.profiles import PROFILES, parse_overrides, profile_from_dict, profile_json, resolve_profile


def test_paper_profile_is_the_dp3_protocol():
    p = PROFILES["paper"]
    assert (p.training.num_epochs, p.training.batch_size, p.training.lr, p.training.betas) == (3000, 128, 1e-4, (0.95, 0.999))
    assert (p.training.lr_warmup_steps, p.training.ema_power, p.training.ema_max_decay) == (500, 0.75, 0.9999)
    assert (p.eval.rollout_every, p.eval.episodes) == (200, 20)
    assert p.dp3.unet.down_dims == (512, 1024, 2048) and p.dp3.scheduler.prediction_type == "sample"
    assert p.dp.scheduler.prediction_type == "epsilon" and p.mba.fusion == "paper"


def test_overrides_are_typed_and_round_trip():
    p = resolve_profile("cpu", parse_overrides(["training.num_epochs=3", "dp3.unet.down_dims=32,64", "mba.teacher_forcing=true",
                                                "training.max_train_episodes=none", "eval.max_steps=40"]))
    assert p.training.num_epochs == 3 and p.dp3.unet.down_dims == (32, 64) and p.mba.teacher_forcing is True
    assert p.training.max_train_episodes is None and p.eval.max_steps == 40
    assert profile_from_dict(json.loads(profile_json(p))) == p


@pytest.mark.parametrize("override,match", [
    ({"training.epochs": "3"}, "unknown field 'epochs'"),
    ({"training.num_epochs": "three"}, "expected int"),
    ({"training.betas": "0.9"}, "expected tuple"),
    ({"mba.fusion": "late"}, "mba.fusion must be one of"),
    ({"training": "3"}, "is a section"),
    ({"dp3.unet.down_dims": "12,24"}, "multiple of n_groups"),
])
def test_bad_overrides_are_one_line_errors(override, match):
    with pytest.raises(MbabenchError, match=match):
        resolve_profile("cpu", override)


def test_unknown_profile_and_malformed_set():
    with pytest.raises(MbabenchError, match="unknown profile"):
        resolve_profile("gpu")
    with pytest.raises(MbabenchError, match="FIELD=VALUE"):
        parse_overrides(["training.num_epochs"])


def test_fields_validated_together_can_change_together_in_any_order():
    a = resolve_profile("cpu", {"dp.image_size": "16", "dp.crop_size": "16"})
    b = resolve_profile("cpu", {"dp.crop_size": "16", "dp.image_size": "16"})
    assert a == b and (a.dp.image_size, a.dp.crop_size) == (16, 16)


def test_a_config_written_before_a_behaviour_field_existed_loads_with_the_old_behaviour():
    """A v0.1.0 run's config.json has no mba.motion_window / training.precision / ...: re-evaluating or
    resuming it must keep the targets and arithmetic it was trained with, not today's defaults."""
    stored = json.loads(profile_json(PROFILES["cpu"]))
    del stored["mba"]["motion_window"], stored["training"]["precision"], stored["eval"]["video_episodes"]
    old = profile_from_dict(stored)
    assert old.mba.motion_window == "observed" and old.training.precision == "fp32" and old.eval.video_episodes == 0
    assert old != resolve_profile("cpu")  # so `train` refuses to resume it under the new settings
    # a config written today keeps what it says
    assert profile_from_dict(json.loads(profile_json(PROFILES["cpu"]))) == resolve_profile("cpu")


def _numeric_fields(cls, seen=None):
    """(dataclass, field) for every int / float / tuple-of-numbers field under `cls`."""
    import dataclasses
    import typing

    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if dataclasses.is_dataclass(typ):
            out += _numeric_fields(typ)
            continue
        leaves = {a for a in typing.get_args(typ) or (typ,) if a is not type(None) and a is not Ellipsis}
        if leaves & {int, float} or (typing.get_origin(typ) is tuple and set(typing.get_args(typ)) & {int, float}):
            out.append((cls, f.name))
    return out


def test_every_numeric_field_has_a_range():
    from mbabench.profiles import RANGES, Profile

    missing = [f"{cls.__name__}.{name}" for cls, name in _numeric_fields(Profile) if name not in RANGES.get(cls, {})]
    assert _numeric_fields(Profile) and not missing, missing


def test_the_committed_profiles_and_task_options_pass_the_checks():
    from mbabench.profiles import check_profile, task_profile
    from mbabench.tasks import select_tasks

    for name, profile in PROFILES.items():
        assert check_profile(profile) is profile
        for spec in select_tasks(suite="all"):
            task_profile(spec, name)


@pytest.mark.parametrize("override,match", [
    ({"training.lr": "nan"}, r"training.lr must be a finite number > 0, got nan"),
    ({"training.lr": "inf"}, r"training.lr must be a finite number > 0"),
    ({"training.betas": "[2,0.999]"}, r"every entry of training.betas must be a finite number in \[0, 1\)"),
    ({"training.eps": "-1"}, r"training.eps must be a finite number > 0, got -1"),
    ({"training.weight_decay": "-0.1"}, r"training.weight_decay must be a finite number >= 0"),
    ({"training.ema_max_decay": "1.5"}, r"training.ema_max_decay must be a finite number in \[0, 1\]"),
    ({"training.ema_inv_gamma": "0"}, r"training.ema_inv_gamma must be a finite number > 0"),
    ({"dp3.n_action_steps": "100"}, r"dp3.n_action_steps \(100\) must be <= dp3.horizon - dp3.n_obs_steps \+ 1 \(15\)"),
    ({"dp.n_obs_steps": "17"}, r"dp.n_obs_steps \(17\) must be <= dp.horizon \(16\)"),
    ({"dp3.horizon": "14"}, r"dp3.horizon \(14\) must be divisible by 4"),
    ({"dp3.unet.n_groups": "0"}, r"dp3.unet.n_groups must be an integer >= 1, got 0"),
    ({"dp.unet.step_embed_dim": "6", "dp.unet.n_groups": "2"}, None),
    ({"dp.unet.step_embed_dim": "5"}, r"dp.unet.step_embed_dim must be an even integer >= 4"),
    ({"mba.train_sampling_steps": "101"}, r"mba.train_sampling_steps \(101\) must be <= dp3.scheduler.num_train_timesteps"),
    ({"eval.seed_base": "4294967295", "eval.episodes": "2"}, r"eval.seed_base \+ eval.episodes - 1 \(4294967296\)"),
    ({"eval.video_episodes": "-1"}, r"eval.video_episodes must be an integer >= 0"),
    ({"dp3.state_mlp": "64,0"}, r"every entry of dp3.state_mlp must be an integer >= 1, got 64,0"),
])
def test_ranges_and_cross_field_rules(override, match):
    if match is None:
        resolve_profile("cpu", override)
        return
    with pytest.raises(MbabenchError, match=match) as e:
        resolve_profile("cpu", override)
    assert len(str(e.value).splitlines()) == 1
