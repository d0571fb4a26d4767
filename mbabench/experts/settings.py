"""A learned expert's settings, resolved like a policy profile: a named profile (`paper`, `cpu`,
`smoke`) of the task's expert, with `--set ppo.warm_start_dagger_rounds=6` (DexArt's PPO) or
`--set vrl3.frames=2400` (Adroit's VRL3) over it. Values are parsed and range-checked by
`mbabench.overrides`, then the expert's cross-field rules run, all before anything is written.

The resolved settings are recorded as `expert_config.json` in the expert's folder, so that a reader
sees what trained it; a resume compares them with the settings stored beside the checkpoint and
refuses any difference that would change what is trained (a longer budget or another evaluation
period is fine: each expert's `FREE_ON_RESUME`).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from pathlib import Path
from typing import Any

from mbabench.errors import MbabenchError
from mbabench.io import read_json, write_json
from mbabench.overrides import apply_tree, check_ranges, override_tree
from mbabench.tasks import TaskSpec

RECORD = "expert_config.json"
FORMAT = 1
# The learned kinds' settings modules (each with PROFILES, RANGES, FREE_ON_RESUME and check_config) and
# the expert's name in messages; the kind is also the `--set` section.
_CONFIGS = {"ppo": ("mbabench.experts.ppo_config", "PPO (DexArt)"),
            "vrl3": ("mbabench.experts.vrl3.config", "VRL3 (Adroit)")}


@dataclasses.dataclass(frozen=True)
class ExpertSettings:
    """What trains one expert: its kind (the `--set` section), the profile it started from, the resolved fields."""

    kind: str
    profile: str
    config: Any  # PPOProfile or VRL3Profile

    def to_dict(self) -> dict:
        return {"expert": self.kind, "profile": self.profile, self.kind: dataclasses.asdict(self.config)}


def config_module(kind: str):
    return importlib.import_module(_CONFIGS[kind][0])


def resolve_settings(spec: TaskSpec, profile: str = "cpu", overrides: dict[str, Any] | None = None) -> ExpertSettings:
    """The settings `train-expert --task spec --profile profile --set ...` trains with; a field of another
    expert's section, an unknown field or a bad value is a one-line error."""
    kind = spec.expert
    if kind not in _CONFIGS:
        raise MbabenchError(f"{spec.id}: the {kind} expert is scripted and needs no training")
    module, title = config_module(kind), _CONFIGS[kind][1]
    if profile not in module.PROFILES:
        raise MbabenchError(f"unknown {title.split()[0]} profile {profile!r}; expected one of {', '.join(module.PROFILES)}")
    fields = _own_section(spec, kind, override_tree(overrides), overrides or {})
    config = apply_tree(module.PROFILES[profile], fields, module.RANGES, f"{kind}.")
    check_ranges(config, module.RANGES, f"{kind}.")
    module.check_config(config)
    return ExpertSettings(kind, profile, config)


def _own_section(spec: TaskSpec, kind: str, tree: dict, overrides: dict) -> dict:
    """The `kind.*` overrides as a tree of fields; any other section, or `kind` set as a whole, is refused,
    naming the section this task's expert takes."""
    title = _CONFIGS[kind][1]
    first_field = dataclasses.fields(config_module(kind).PROFILES["paper"])[0].name
    for section, value in tree.items():
        if section != kind or not isinstance(value, dict):
            key = next(k for k in overrides if k.split(".")[0] == section)
            flag = next((f" (or --{f.replace('_', '-')})" for f, k in FLAG_FIELDS.items() if k == key), "")
            other = f"a setting of the {_CONFIGS[section][1]} expert; " if section in _CONFIGS and section != kind else ""
            raise MbabenchError(f"--set {key}{flag}: {other}{spec.id} trains the {title} expert, whose settings are "
                                f"{kind}.FIELD (e.g. {kind}.{first_field})")
    return tree.get(kind, {})


def record_settings(folder: Path, spec: TaskSpec, settings: ExpertSettings) -> None:
    """Write `<folder>/expert_config.json` (atomically): the task, the expert, the profile and every field."""
    write_json(Path(folder) / RECORD, {"format": FORMAT, "task": spec.id, **settings.to_dict()})


def read_settings(folder: Path | str) -> dict:
    """The record `record_settings` wrote (for reports and readers)."""
    path = Path(folder) / RECORD
    if not path.is_file():
        raise MbabenchError(f"no expert settings at {path} (written by `mbabench train-expert`)")
    return read_json(path)


def refuse_other_settings(checkpoint: Path, stored: dict, settings: ExpertSettings) -> None:
    """Refuse to resume `checkpoint`, trained with `stored` (its fields as saved with it), under settings that
    would train something else. Fields `stored` predates are not compared."""
    free = config_module(settings.kind).FREE_ON_RESUME
    asked = json.loads(json.dumps(dataclasses.asdict(settings.config)))  # tuples as lists, as stored
    changed = [f"{settings.kind}.{k}: {stored[k]!r} -> {asked[k]!r}" for k in sorted(asked)
               if k in stored and k not in free and stored[k] != asked[k]]
    if changed:
        raise MbabenchError(f"{checkpoint} was trained with other settings ({'; '.join(changed)}); resume with the "
                            f"settings it was trained with (its folder's {RECORD}) or start over with --no-resume --overwrite")


# `train-expert`'s shorthand flags and the `--set` field each stands for.
FLAG_FIELDS = {"frames": "vrl3.frames", "timesteps": "ppo.total_timesteps", "warm_start": "ppo.warm_start_episodes",
               "stage2_updates": "vrl3.stage2_updates", "stage2_bc_weight": "vrl3.stage2_bc_weight",
               "eval_every": "vrl3.eval_every_frames", "snapshots": "vrl3.snapshots", "encoder": "vrl3.encoder_weights"}


def flag_overrides(**flags) -> dict[str, Any]:
    """The `--set` fields of the shorthand flags given (None or False: not given)."""
    return {FLAG_FIELDS[name]: str(value) for name, value in flags.items() if value is not None and value is not False}
