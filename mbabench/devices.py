"""The `--device` rule, stated once for every verb and the sweep, and what a sitting ran on.

Torch is imported inside the functions: checking a `--device` name needs neither torch nor a GPU, so a
Ray driver on a CPU head can name its workers' `cuda`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mbabench.errors import MbabenchError

if TYPE_CHECKING:
    import torch


DEVICES = "auto, cpu or cuda[:k]"  # what every `--device` accepts: the devices mbabench is run and tested on


def check_device_name(device: str) -> None:
    """The `--device` syntax alone (no CUDA needed): a Ray driver without GPUs may name its workers' `cuda`."""
    base, colon, index = device.partition(":")
    if base not in ("auto", "cpu", "cuda") or (colon and (base != "cuda" or not index.isdigit())):
        raise MbabenchError(f"unknown device {device!r}; use {DEVICES}")


def resolve_device(device: str, auto: str = "cuda") -> "torch.device":
    """`auto` -> the `auto` device if it is available, else cpu; `cuda[:k]` must be a GPU this process sees.

    The policies and VRL3 prefer a GPU (`auto="cuda"`); SB3's PPO runs its MLP faster on the CPU
    (its own warning says so), so the PPO expert passes `auto="cpu"`. Checked here, before a trainer
    touches anything on disk, so that `cuda:3` on a 2-GPU node is a one-line error, not a CUDA
    traceback after `--no-resume` has cleared the run.
    """
    import torch

    check_device_name(device)
    if device == "auto":
        return torch.device("cuda" if auto == "cuda" and torch.cuda.is_available() else "cpu")
    if device == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise MbabenchError(f"device {device!r} requested but CUDA is not available")
    dev = torch.device(device)
    visible = torch.cuda.device_count()
    if dev.index is not None and dev.index >= visible:
        raise MbabenchError(f"device {device!r} requested but this process sees {visible} GPU(s) "
                            f"(cuda:0 to cuda:{visible - 1}; CUDA_VISIBLE_DEVICES renumbers them)")
    return dev


def hardware_label(device: "torch.device") -> str:
    """What one sitting of a run computed on, kept in its result so that its hours read as GPU-hours or
    CPU core-hours: the GPU's name, or the CPU with torch's thread count (core-hours only at one thread)."""
    import torch

    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    if device.type == "cpu":
        n = torch.get_num_threads()
        return f"cpu, {n} thread{'' if n == 1 else 's'}"
    return device.type
