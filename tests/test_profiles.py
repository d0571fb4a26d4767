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
