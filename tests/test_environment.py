"""mbabench.environment: what a run records about the CPU, kernels and threads it computed with."""

import json

import torch

from mbabench.environment import cpu_model_and_flags, environment


def test_cpu_model_and_the_flags_that_pick_kernels(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Some CPU 9000\nflags\t\t: fpu sse2 avx2 fma avx512f avx512_bf16 amx_tile amx_bf16\n")
    assert cpu_model_and_flags(info) == ("Some CPU 9000", ["amx_bf16", "amx_tile", "avx2", "avx512_bf16", "avx512f", "fma"])
    model, flags = cpu_model_and_flags(tmp_path / "missing")
    assert model and flags == []


def test_the_record_is_plain_json_with_the_kernel_settings(monkeypatch):
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Sandybridge")
    env = json.loads(json.dumps(environment()))
    assert env["torch_threads"] == torch.get_num_threads()
    assert env["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert env["variables"]["OPENBLAS_CORETYPE"] == "Sandybridge" and env["numpy_blas"]
