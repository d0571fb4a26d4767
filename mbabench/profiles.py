"""Run profiles: `paper` (the full DP3 protocol), `cpu` (small, one MetaWorld run in <= 20 min on one
core) and `smoke` (seconds, for tests), as typed dataclasses. Any field can be overridden with a
dotted path (`--set training.num_epochs=3`, `--set dp3.unet.down_dims=64,128`); overrides are
checked against field names and types. The resolved profile is written to every run folder.

A plug-in policy with settings of its own (`mbabench.policies.registry`) adds a section named after it
(`--set flow.num_steps=5`), with its value for the profile; a run's config.json written when a plug-in
was installed still reads back, and compares equal, once it is uninstalled (its section is dropped).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mbabench.errors import MbabenchError
from mbabench.overrides import (COUNT, FRACTION, NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, SEED, Range, apply_tree,
                                check_ranges, dotted, override_tree)
from mbabench.policies.diffusion_head import SchedulerConfig
from mbabench.policies.dp import DPConfig
from mbabench.policies.dp3 import DP3Config
from mbabench.policies.mba import MBAConfig
from mbabench.policies.unet1d import UNetConfig

if TYPE_CHECKING:
    from mbabench.tasks import TaskSpec

PROTOCOLS = ("mbabench", "dp3")


@dataclasses.dataclass(frozen=True)
class TrainingConfig:
    """DP3's optimisation (docs/protocol.md#optimiser-and-schedule)."""

    num_epochs: int = 3000
    batch_size: int = 128
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    eps: float = 1e-8
    weight_decay: float = 1e-6
    lr_warmup_steps: int = 500
    """diffusers cosine schedule warmup, stepped every batch"""
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    ema_inv_gamma: float = 1.0
    ema_update_after_step: int = 0
    checkpoint_every: int = 200
    """epochs between checkpoints (also written after every evaluation and at the end)"""
    max_train_episodes: int | None = None
    """DP3's downsampling of training episodes (DexArt: 90); None keeps all"""
    num_workers: int = 0
    """DataLoader workers (the demo store is in memory; 0 is fastest on a few cores)"""
    precision: str = "fp32"
    """`fp32` or `bf16` (torch.autocast for training and evaluation; normalizers, scheduler arithmetic,
    loss reduction, optimizer and EMA stay fp32); bf16 falls back to fp32 where unsupported"""
    fast_path: bool = True
    """the fast hot path (critical-point PointNet backward, channels-last bf16 images); False = the
    plain eager reference implementation (same parameters and maths; `mbabench bench` compares them)"""
    compile: bool = False
    """torch.compile the PointNet's per-point MLP (opt-in: needs a C++ compiler on CPU; pays a
    one-off compile of tens of seconds, see docs/measurements.md#the-cpu-profile)"""
    max_steps_per_epoch: int | None = None
    """cap on batches per epoch (Diffusion Policy's debug `max_train_steps`), so that `smoke` stays
    seconds long on a full 100-demo store; None = one full pass, DP3's epoch"""
    clip_actions: bool = False
    """clip demo actions to the env's action space [-1, 1] at load, before the normalizer is fitted
    (the env clips them anyway; DP3 trains on the unclipped ones)"""

    def __post_init__(self):
        # Choices here; numeric ranges in RANGES, checked when a profile is resolved (before a run folder is touched).
        from mbabench.precision import PRECISIONS

        if self.precision not in PRECISIONS:
            raise MbabenchError(f"training.precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    rollout_every: int = 200
    """evaluate at the end of every epoch with epoch % rollout_every == 0 (DP3: 0, 200, ..., 2800)"""
    episodes: int = 20
    protocol: str = "mbabench"
    """`mbabench`: fixed seeds, every step inspected; `dp3`: DP3's unseeded resets and deque quirk"""
    max_steps: int | None = None
    """cap on env steps per episode below the task's `eval_steps` (smoke tests); None = the task's"""
    num_points: int | None = None
    """points per evaluation cloud; None = the task registry's (MetaWorld DP3 evaluates on 512)"""
    seed_base: int = 100_000
    """evaluation episode k resets with seed seed_base + k (mbabench protocol); far from demo seeds"""
    vector: str = "sync"
    """gymnasium vector env: `sync` (one process) or `async` (one process per episode)"""
    video_episodes: int = 0
    """rollout videos of the first k episodes of every evaluation (<run>/videos/); 0 = none"""
    video_size: int = 256
    """video frame size in pixels (a second render of the suite's camera; observations are unchanged)"""

    def __post_init__(self):
        if self.protocol not in PROTOCOLS:
            raise MbabenchError(f"eval.protocol must be one of {', '.join(PROTOCOLS)}, got {self.protocol!r}")
        if self.vector not in ("sync", "async"):
            raise MbabenchError(f"eval.vector must be sync or async, got {self.vector!r}")


@dataclasses.dataclass(frozen=True)
class Profile:
    name: str
    training: TrainingConfig = TrainingConfig()
    eval: EvalConfig = EvalConfig()
    dp3: DP3Config = DP3Config()
    dp: DPConfig = DPConfig()
    mba: MBAConfig = MBAConfig()


# The cpu profile's denoiser: Simple-DP3's layout (one block per level, one mid block) at half
# Simple-DP3's widths, 2.7M parameters with the DP3 encoder (Simple-DP3: 7.4M; DP3: 255M), because
# full-width Simple-DP3 steps do not fit a 20-min run on one core (timings: docs/measurements.md).
_CPU_UNET = UNetConfig(down_dims=(64, 128, 256), step_embed_dim=64, blocks_per_level=1, mid_blocks=1)

PROFILES: dict[str, Profile] = {
    # The full protocol: 3000 epochs, 15 evaluations of 20 episodes, the reference architectures.
    "paper": Profile("paper"),
    # Sized for CPUs: small UNets, batch 64, 21 epochs (~590 steps with 9 demos), evaluations of 10
    # episodes at epochs 0, 10, 20 (the last = the final checkpoint), the first 2 of each also written as
    # rollout videos (one more render per step of those episodes, then encoding); run times per policy are in
    # docs/measurements.md (DP is ResNet-18 bound, hence its longer runs).
    # bf16 autocast: on this AMX CPU the training step with the fast path is 1.1-2.0x faster than
    # fp32 eager (`mbabench bench policy`; DP3 most), and success held within 10-episode noise
    # (docs/measurements.md#speed-bench-policy-bench-eval); inference at batch 1 is slower in bf16 here, a few seconds per evaluation.
    # DP resizes the 84x84 renders to 48 and crops 44 (about the 76/84 ratio) to keep ResNet-18
    # affordable: it reached the same drawer-open success as 64/58 at about 0.74x the run time;
    # lr 3e-4 (DP3: 1e-4) because ~600 steps are 70x fewer than the protocol's 42k.
    # DP predicts the clean `sample` here, not `epsilon` as in the paper profile: in a cpu run's few
    # hundred steps epsilon-DP's sampled actions came no closer to the held-out demo than zeros and it
    # never succeeded, while sample-DP learned (numbers: docs/measurements.md).
    "cpu": Profile(
        "cpu",
        training=TrainingConfig(num_epochs=21, batch_size=64, lr=3e-4, lr_warmup_steps=50, checkpoint_every=5, precision="bf16"),
        eval=EvalConfig(rollout_every=10, episodes=10, video_episodes=2),
        dp3=DP3Config(unet=_CPU_UNET),
        dp=DPConfig(image_size=48, crop_size=44, unet=_CPU_UNET,
                    scheduler=SchedulerConfig(prediction_type="sample", num_inference_steps=10)),
    ),
    # Seconds: tiny widths, 2 epochs, 2 episodes of 16 steps.
    "smoke": Profile(
        "smoke",
        training=TrainingConfig(num_epochs=2, batch_size=16, lr_warmup_steps=2, checkpoint_every=1, max_steps_per_epoch=8),
        eval=EvalConfig(rollout_every=1, episodes=2, max_steps=16),
        dp3=DP3Config(encoder_output_dim=16, state_mlp=(16, 16), unet=UNetConfig(down_dims=(16, 32), n_groups=4, step_embed_dim=16, blocks_per_level=1, mid_blocks=1),
                      scheduler=SchedulerConfig(prediction_type="sample", num_inference_steps=3)),
        dp=DPConfig(image_size=32, crop_size=28, unet=UNetConfig(down_dims=(16, 32), n_groups=4, step_embed_dim=16, blocks_per_level=1, mid_blocks=1),
                    scheduler=SchedulerConfig(prediction_type="epsilon", num_inference_steps=3)),
    ),
}


# Every numeric field of a profile, by the dataclass that holds it (tests/test_profiles.py checks
# that none is missing). Choices (precision, protocol, fusion, ...) are checked by the dataclasses.
RANGES: dict[type, dict[str, Range]] = {
    TrainingConfig: {"num_epochs": COUNT, "batch_size": COUNT, "lr": POSITIVE, "betas": FRACTION, "eps": POSITIVE,
                     "weight_decay": NON_NEGATIVE, "lr_warmup_steps": NON_NEGATIVE_INT, "ema_power": POSITIVE,
                     "ema_max_decay": Range(0, 1), "ema_inv_gamma": POSITIVE, "ema_update_after_step": NON_NEGATIVE_INT,
                     "checkpoint_every": COUNT, "max_train_episodes": COUNT, "num_workers": NON_NEGATIVE_INT,
                     "max_steps_per_epoch": COUNT},
    EvalConfig: {"rollout_every": COUNT, "episodes": COUNT, "max_steps": COUNT, "num_points": COUNT, "seed_base": SEED,
                 "video_episodes": NON_NEGATIVE_INT, "video_size": Range(16, integer=True, even=True)},
    DP3Config: {"horizon": COUNT, "n_obs_steps": COUNT, "n_action_steps": COUNT, "encoder_output_dim": COUNT,
                "state_mlp": COUNT},
    DPConfig: {"horizon": COUNT, "n_obs_steps": COUNT, "n_action_steps": COUNT, "image_size": COUNT, "crop_size": COUNT},
    MBAConfig: {"motion_embed_dim": COUNT, "train_sampling_steps": COUNT},
    # the sinusoidal step embedding splits its width in sin/cos halves of at least two frequencies
    UNetConfig: {"down_dims": COUNT, "kernel_size": COUNT, "n_groups": COUNT, "step_embed_dim": Range(4, integer=True, even=True),
                 "blocks_per_level": COUNT, "mid_blocks": COUNT},
    SchedulerConfig: {"num_train_timesteps": COUNT, "num_inference_steps": COUNT},
}


def check_profile(profile: Profile) -> Profile:
    """Every field in its range, then the rules that tie fields together, in one place: the horizon
    holds the observed frames and the executed chunk, the UNet can halve it, MBA's training chain has
    the steps it samples, the evaluation seeds are valid seeds."""
    check_ranges(profile, RANGES)
    for name in ("dp3", "dp"):
        c = getattr(profile, name)
        if c.n_obs_steps > c.horizon:
            raise MbabenchError(f"{name}.n_obs_steps ({c.n_obs_steps}) must be <= {name}.horizon ({c.horizon})")
        if c.n_obs_steps - 1 + c.n_action_steps > c.horizon:
            raise MbabenchError(f"{name}.n_action_steps ({c.n_action_steps}) must be <= {name}.horizon - "
                                f"{name}.n_obs_steps + 1 ({c.horizon - c.n_obs_steps + 1}): the executed chunk starts at "
                                "the newest observed frame and must end inside the predicted horizon")
        factor = 2 ** (len(c.unet.down_dims) - 1)
        if c.horizon % factor:
            raise MbabenchError(f"{name}.horizon ({c.horizon}) must be divisible by {factor}: the UNet halves it "
                                f"{len(c.unet.down_dims) - 1} time(s) ({name}.unet.down_dims has {len(c.unet.down_dims)} levels)")
        steps = profile.mba.train_sampling_steps
        if steps is not None and steps > c.scheduler.num_train_timesteps:
            raise MbabenchError(f"mba.train_sampling_steps ({steps}) must be <= {name}.scheduler.num_train_timesteps "
                                f"({c.scheduler.num_train_timesteps})")
    e = profile.eval
    if e.seed_base + e.episodes - 1 > SEED.high:
        raise MbabenchError(f"eval.seed_base + eval.episodes - 1 ({e.seed_base + e.episodes - 1}) must be <= {SEED.high} "
                            "(episode k resets with seed seed_base + k)")
    return profile


@functools.lru_cache(maxsize=None)
def _profile_class(sections: tuple[tuple[str, type], ...]) -> type:
    """Profile with one more frozen section per plug-in (the class itself when there is none)."""
    if not sections:
        return Profile
    fields = [(name, cls, dataclasses.field(default_factory=cls)) for name, cls in sections]
    return dataclasses.make_dataclass("Profile", fields, bases=(Profile,), frozen=True)


def with_plugin_sections(profile: Profile) -> Profile:
    """`profile` with a section for every registered plug-in that has settings: the one it already has, or
    the plug-in's value for this profile (`PolicySpec.profile_defaults`), or the config's defaults."""
    from mbabench.policies.registry import plugin_sections

    specs = plugin_sections()
    cls = _profile_class(tuple((name, spec.config) for name, spec in specs.items()))
    if type(profile) is cls:
        return profile
    values = {f.name: getattr(profile, f.name) for f in dataclasses.fields(Profile)}
    for name, spec in specs.items():
        have = getattr(profile, name, None)
        values[name] = have if isinstance(have, spec.config) else spec.profile_defaults.get(profile.name, spec.config())
    return cls(**values)


def section_names() -> set[str]:
    """Top-level fields a profile has now: Profile's own and the registered plug-ins'."""
    return {f.name for f in dataclasses.fields(with_plugin_sections(PROFILES["smoke"]))}


def resolve_profile(name: str, overrides: dict[str, Any] | None = None) -> Profile:
    """The named profile with dotted-path overrides applied (values may be CLI strings)."""
    if name not in PROFILES:
        raise MbabenchError(f"unknown profile {name!r}; expected one of {', '.join(PROFILES)}")
    return override_profile(PROFILES[name], overrides)


def override_profile(profile: Profile, overrides: dict[str, Any] | None = None) -> Profile:
    """`profile` with dotted-path overrides applied (a run's saved profile, re-evaluated with `--set eval.*`)."""
    profile = with_plugin_sections(profile)
    if "name" in (overrides or {}):
        raise MbabenchError("override name: the profile name is fixed (it names the run folder)")
    return check_profile(apply_tree(profile, override_tree(overrides), RANGES))


def parse_overrides(items: list[str] | None) -> dict[str, str]:
    """['training.num_epochs=3', ...] -> {'training.num_epochs': '3'}."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise MbabenchError(f"--set {item!r}: expected FIELD=VALUE, e.g. training.num_epochs=3")
        key, value = item.split("=", 1)
        out[key.strip()] = value.strip()
    return out


def profile_to_dict(profile: Profile) -> dict:
    return dataclasses.asdict(profile)


# Fields added after v0.1.0 whose default changes what a run does, with the value every run written
# before the field existed behaved as. A config.json that lacks one of them is read with this value,
# not today's default, so that re-evaluating an old run (`eval --video`, the motion error) or resuming
# it does not silently switch its object targets, precision or demo actions; a plain `train` of such a
# run's key then says "other settings" instead of continuing under, or reusing, new settings.
LEGACY_DEFAULTS: dict[str, Any] = {
    "mba.motion_window": "observed",   # v0.1.0 read object_motion at the observed frames
    "training.precision": "fp32",
    "training.fast_path": False,       # the plain eager path (the fast one matches it within tolerance)
    "training.clip_actions": False,
    "eval.video_episodes": 0,
}


def profile_from_dict(raw: dict, source: Path | str | None = None) -> Profile:
    """Rebuild a profile from its config.json form (values re-checked through the override parser and
    the ranges); fields the stored profile predates take their `LEGACY_DEFAULTS` value. A refused
    value's error names `source`, the file it came from."""
    try:
        base = resolve_profile(raw["name"])
        known = section_names()  # a section of a plug-in no longer installed is dropped: it configured nothing here
        flat = dotted({k: v for k, v in raw.items() if k != "name" and k in known})
        for key, value in LEGACY_DEFAULTS.items():
            flat.setdefault(key, value)
        return resolve_profile(base.name, flat)
    except MbabenchError as e:
        raise MbabenchError(f"{source}: {e}") if source is not None else e from None


def task_profile(spec: "TaskSpec", profile: str, overrides: dict | None = None) -> Profile:
    """The profile a run of `spec` trains with: the task's own training options (tasks.yaml, e.g.
    DexArt's 90 training demos) over the named profile, the user's overrides over both."""
    return resolve_profile(profile, {**spec.training_overrides, **(overrides or {})})


def profile_differences(saved: Profile, wanted: Profile) -> list[str]:
    """The fields where two profiles differ, as 'field: saved -> wanted' (what a refused resume names)."""
    a, b = dotted(profile_to_dict(saved)), dotted(profile_to_dict(wanted))
    return [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in sorted(a.keys() | b.keys()) if a.get(k) != b.get(k)]


def stored_profile_differences(folder: Path | str, wanted: Profile) -> list[str]:
    """How the profile a run folder was made with (its config.json) differs from `wanted`; [] when it
    does not, or when the folder has no config.json yet. A run folder is named by task, policy, profile,
    seed and demo set, not by overrides: this is what keeps `--set` from silently reusing runs of other settings."""
    from mbabench import constants as C
    from mbabench.io import read_json

    path = Path(folder) / C.RUN_CONFIG
    if not path.exists():
        return []
    saved = read_json(path)
    if not isinstance(saved, dict) or not isinstance(saved.get("profile"), dict):
        raise MbabenchError(f"{path}: not a run configuration (no profile); pass --no-resume to start the run over")
    from mbabench.policies.registry import get_registry, plugin_sections

    # Another plug-in's section configures nothing in this run: `--set flow.num_steps=5` in a sweep of dp3
    # and flow keeps the dp3 runs made without it.
    own = str(saved.get("policy", "")).removesuffix(C.MBA_SUFFIX)
    others = set(plugin_sections()) - {own}
    differences = [d for d in profile_differences(profile_from_dict(saved["profile"], source=path), wanted)
                   if d.split(".", 1)[0] not in others]
    # Two plug-ins may take the same name at different times (one uninstalled, another installed): the run
    # belongs to the code it was made with. Its version is not compared (a bug-fix release continues it).
    plugin = saved.get(C.RUN_PLUGIN)
    made_by = plugin.get("reference") if isinstance(plugin, dict) else None
    now = get_registry().specs.get(str(saved.get("policy", "")))
    if made_by and now is not None and not now.builtin and now.reference != made_by:
        differences.insert(0, f"policy {saved['policy']}: {made_by!r} -> {now.reference!r}")
    return differences


def profile_json(profile: Profile) -> str:
    return json.dumps(profile_to_dict(profile), indent=2, sort_keys=True)
