"""The `--device` rule every verb and the sweep share: which names are accepted, and when a GPU must exist."""

import subprocess
import sys

import pytest
import torch

from mbabench.devices import check_device_name, resolve_device
from mbabench.errors import MbabenchError


@pytest.mark.parametrize("gpu", [False, True])
def test_auto_prefers_a_gpu_except_where_the_cpu_is_asked_for(monkeypatch, gpu):
    """The policies and VRL3 take a GPU when there is one; SB3's PPO (`auto="cpu"`) stays on the CPU."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: gpu)
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto", auto="cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cuda" if gpu else "cpu")


@pytest.mark.parametrize("name", ["gpu0", "tpu", "mps", "meta", "cpu:0", "cuda:", "cuda:x", "cuda:-1", "auto:1", ""])
def test_only_the_documented_names_are_accepted(name):
    """torch.device would take mps or meta, which no trainer here is run or tested on."""
    with pytest.raises(MbabenchError, match=r"unknown device .*; use auto, cpu or cuda\[:k\]"):
        resolve_device(name)
    with pytest.raises(MbabenchError, match="unknown device"):
        check_device_name(name)


def test_cuda_needs_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    check_device_name("cuda:1")  # the syntax alone: a Ray driver without GPUs names its workers' device
    for name in ("cuda", "cuda:0"):
        with pytest.raises(MbabenchError, match=f"device '{name}' requested but CUDA is not available"):
            resolve_device(name)


def test_a_gpu_index_beyond_the_visible_ones_is_refused(monkeypatch):
    """cuda:3 on a node with two visible GPUs used to fail inside CUDA, after a trainer had begun."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("cuda") == torch.device("cuda")
    assert resolve_device("cuda:1") == torch.device("cuda:1")
    with pytest.raises(MbabenchError, match=r"'cuda:2' requested but this process sees 2 GPU\(s\) \(cuda:0 to cuda:1"):
        resolve_device("cuda:2")


def test_check_sweep_args_names_a_gpu_device_without_torch_or_a_gpu():
    """A Ray driver on a CPU head names its workers' cuda device: the check needs neither torch nor CUDA."""
    code = ("import sys; from mbabench.sweep import check_sweep_args; "
            "check_sweep_args(executor='ray', device='cuda:1'); print('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "False"


def test_check_sweep_args_on_the_cpu_does_not_load_torch():
    """Only a local cuda device asks torch (is the GPU there?); auto and cpu are a name check."""
    code = ("import sys; from mbabench.sweep import check_sweep_args; "
            "check_sweep_args(device='auto'); check_sweep_args(device='cpu'); print('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "False"
