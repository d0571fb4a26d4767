"""What a run computed with, beyond its code and settings: the CPU, the kernels torch and numpy picked
for it, and the thread counts. Runs are bit-identical only where all of these match
(docs/determinism.md); a run records them per sitting so that a reader can tell why two runs differ.
Nothing here is compared on resume: only the profile is (profiles.stored_profile_differences)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

KERNEL_VARIABLES = ("ATEN_CPU_CAPABILITY", "OPENBLAS_CORETYPE", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                    "OPENBLAS_NUM_THREADS", "MKL_CBWR", "NPY_DISABLE_CPU_FEATURES")
# CPU flags that select other kernels (AVX-512 and AMX paths in oneDNN, MKL, OpenBLAS, numpy)
_FLAG_PREFIXES = ("avx512", "amx", "avx2", "avx_vnni", "fma")


def cpu_model_and_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> tuple[str, list[str]]:
    """The CPU's model name and its kernel-relevant flags (Linux); the platform's processor elsewhere."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return platform.processor() or platform.machine(), []
    fields = dict(line.split(":", 1) for line in text.splitlines()[:40] if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    flags = sorted(f for f in fields.get("flags", "").split() if f.startswith(_FLAG_PREFIXES))
    return fields.get("model name", platform.machine()), flags


def numpy_blas() -> str:
    """numpy's BLAS and, for OpenBLAS, the core type it dispatched to (e.g. 'scipy-openblas 0.3.31 Zen')."""
    import ctypes

    import numpy

    blas = numpy.show_config(mode="dicts").get("Build Dependencies", {}).get("blas", {})
    label = f"{blas.get('name', 'unknown')} {blas.get('version', '')}".strip()
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return label
    for lib in sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and line.endswith(".so")}):
        core = getattr(ctypes.CDLL(lib), "scipy_openblas_get_corename64_", None) or getattr(ctypes.CDLL(lib), "openblas_get_corename", None)
        if core is not None:
            core.restype = ctypes.c_char_p
            return f"{label} {core().decode()}"
    return label


def environment() -> dict:
    """One sitting's computing environment, as plain JSON values."""
    import numpy
    import torch

    model, flags = cpu_model_and_flags()
    return {
        "cpu": model, "cpu_flags": flags, "cores": os.cpu_count(),
        "torch": torch.__version__, "numpy": numpy.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(), "torch_interop_threads": torch.get_num_interop_threads(),
        "numpy_blas": numpy_blas(),
        "variables": {k: os.environ[k] for k in KERNEL_VARIABLES if k in os.environ},
    }
