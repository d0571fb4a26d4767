"""Expert agents that generate demonstrations: scripted (MetaWorld), VRL3 (Adroit), PPO (DexArt), and the
privileged-state scripted experts of Adroit and DexArt that stand in where no learned checkpoint exists.

Each expert module exposes
  `load_expert(spec, checkpoint: Path | None) -> Expert`   (a clear MbabenchError if no checkpoint
                                                            exists, naming the command that trains one)
  `train(spec, out: Path, settings: ExpertSettings, device: str, resume: bool) -> Path`
                                                           (experts that are learned, with the settings
                                                            `experts.settings` resolves; returns the checkpoint)
where an `Expert` has `reset()` and `act(obs: dict) -> np.ndarray` (deterministic action for one env),
and optionally `needs_render = False` when it acts on state only (demo generation then probes
episodes without cameras and renders only the ones it keeps; the default is True).
Modules are imported lazily so that MetaWorld users never import SAPIEN or SB3.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Protocol

import numpy as np

from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec

# Every expert kind by name (tasks.yaml `expert` / `fallback_expert`, `--expert NAME`): its module and its suite.
KINDS = {
    "scripted": ("mbabench.experts.metaworld_scripted", "metaworld"),
    "vrl3": ("mbabench.experts.vrl3", "adroit"),
    "ppo": ("mbabench.experts.ppo", "dexart"),
    "dexart_scripted": ("mbabench.experts.dexart_scripted", "dexart"),
    "adroit_scripted": ("mbabench.experts.adroit_scripted", "adroit"),
}
_MODULES = {kind: module for kind, (module, _) in KINDS.items()}
LEARNED = {"vrl3": "checkpoint.pt", "ppo": "ppo_policy.pt"}  # kinds that need a checkpoint, and its file name

DEFAULT_EXPERT_DIR = Path("data/experts")


class Expert(Protocol):
    def reset(self) -> None: ...

    def act(self, obs: dict) -> np.ndarray: ...


def expert_dir(out: Path | str, spec: TaskSpec) -> Path:
    """Where a learned expert of `spec` lives: `<out>/<suite>/<task>/`."""
    return Path(out) / spec.suite / spec.name


def find_checkpoint(spec: TaskSpec, checkpoint: Path | None, filename: str, kind: str) -> Path:
    """Resolve `--expert`: None (the default folder), a checkpoint file, a task folder, or the experts
    root holding `<suite>/<task>/`. The error names the command that trains the missing expert."""
    if checkpoint is None:
        candidates = [expert_dir(DEFAULT_EXPERT_DIR, spec) / filename]
    elif checkpoint.is_dir():
        candidates = [checkpoint / filename, expert_dir(checkpoint, spec) / filename]
    else:
        candidates = [checkpoint]
    for path in candidates:
        if path.is_file():
            return path
    raise MbabenchError(f"no {kind} expert checkpoint for {spec.id} (looked in {', '.join(map(str, candidates))}); "
                        f"train one with `mbabench train-expert --task {spec.id}` (or pass its folder with --expert)")


def _module(spec: TaskSpec, kind: str | None = None):
    return importlib.import_module(_MODULES[kind or spec.expert])


def default_kind(spec: TaskSpec, checkpoint: Path | None = None) -> str:
    """The task's registry expert, or its `fallback_expert` when that one is learned and `checkpoint`
    (as `--expert` takes it: None, a file, a task folder or the experts root) holds none of it: VRL3
    stays the Adroit default wherever a VRL3 checkpoint exists."""
    if spec.expert in LEARNED and spec.fallback_expert:
        checkpoint = Path(checkpoint) if checkpoint else None
        module = _module(spec)
        if hasattr(module, "has_checkpoint"):  # PPO: a folder of SB3 zips is an error, not a fallback
            return spec.expert if module.has_checkpoint(spec, checkpoint) else spec.fallback_expert
        try:
            find_checkpoint(spec, checkpoint, LEARNED[spec.expert], spec.expert)
        except MbabenchError:
            return spec.fallback_expert
    return spec.expert


def resolve_expert(spec: TaskSpec, expert: str | Path | None = None) -> tuple[str, Expert]:
    """(kind, expert) for `--expert`: None (the default kind), a kind name, or a checkpoint path of the
    task's learned expert. A kind of another suite is a one-line error."""
    if expert is None:
        kind, checkpoint = default_kind(spec), None
    elif str(expert) in KINDS:
        kind, checkpoint = str(expert), None
    elif Path(expert).exists():
        kind, checkpoint = spec.expert, Path(expert)
    else:
        raise MbabenchError(f"unknown expert {str(expert)!r}: neither an expert kind ({', '.join(KINDS)}) nor an "
                            "existing checkpoint path")
    if KINDS[kind][1] != spec.suite:
        raise MbabenchError(f"{spec.id}: the {kind} expert is for {KINDS[kind][1]} tasks, not {spec.suite} ones")
    return kind, _module(spec, kind).load_expert(spec, checkpoint)


def load_expert(spec: TaskSpec, checkpoint: Path | str | None = None) -> Expert:
    return _module(spec).load_expert(spec, Path(checkpoint) if checkpoint else None)


def train_expert(spec: TaskSpec, out: Path | str = DEFAULT_EXPERT_DIR, profile: str = "cpu",
                 overrides: dict | None = None, device: str = "auto", resume: bool = True, overwrite: bool = False,
                 **inputs) -> Path:
    """Train a learned expert with `profile`'s settings and the `--set` `overrides` over them (`ppo.*` or
    `vrl3.*`, `mbabench.experts.settings`), all checked before anything is written; `inputs` are what
    an expert takes besides its settings (VRL3: demos; both: seed, console), passed on only when set.

    `resume=False` starts over; over a trained expert's checkpoint (hours of training, and the source of
    the demos) only with `overwrite` as well, as `train` treats a finished run."""
    import inspect

    from mbabench.experts.settings import resolve_settings

    if overwrite and resume:
        raise MbabenchError("--overwrite discards a trained expert to train it again: give it with --no-resume")
    settings = resolve_settings(spec, profile, overrides)  # a scripted expert is refused here
    trained = expert_dir(out, spec) / LEARNED.get(spec.expert, "")
    if not resume and not overwrite and trained.is_file():
        raise MbabenchError(f"{trained.parent} holds an expert's checkpoint ({trained.name}, trained or part-trained); "
                            "--no-resume keeps it: add --overwrite to discard it and train again, or give another --out")
    module = _module(spec)
    inputs = {k: v for k, v in inputs.items() if v is not None}
    unknown = [k for k in inputs if k not in inspect.signature(module.train).parameters]
    if unknown:
        raise MbabenchError(f"{', '.join('--' + k.replace('_', '-') for k in unknown)}: the {spec.expert} expert of "
                            f"{spec.id} takes none")
    return module.train(spec, out=expert_dir(out, spec), settings=settings, device=device, resume=resume, **inputs)
