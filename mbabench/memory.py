"""How a run holds its memory: glibc's allocator kept to a few arenas, freed pages handed back to the
OS between training and evaluation, and the process's peak resident set size.

A `cpu` run mixes torch's intra-op threads, Mesa's render threads and the main thread; glibc gives
each thread that meets a locked arena a new one (up to 8 per core) and keeps what each arena frees,
so a process's resident memory grows with its thread count, not with what it holds. None of this
changes what is computed: the same values land in other pages.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import resource
import sys

MALLOC_ARENAS = 2  # glibc's M_ARENA_MAX for a mbabench process (measured: 0.2 GB less at import than glibc's default)
_M_ARENA_MAX = -8  # mallopt's parameter number (glibc malloc.h)


# Peak resident memory (GiB) of one `cpu`-profile run with 20-episode evaluations (docs/measurements.md).
# DP and DP+MBA were not measured; the largest measured value stands in for them.
RUN_PEAK_GB = {"dp3": 2.35, "dp3_mba": 2.45}


def run_peak_gb(policy: str) -> float:
    return RUN_PEAK_GB.get(policy, max(RUN_PEAK_GB.values()))


def available_memory_bytes(meminfo: str = "/proc/meminfo") -> int | None:
    """The memory the kernel says new work can use without swapping (MemAvailable); None where unknown."""
    try:
        for line in open(meminfo):
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def physical_memory_bytes() -> int | None:
    """This machine's RAM; None where the OS does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None


def workers_memory_warning(policies, workers: int, available: int | None = None) -> str | None:
    """A warning when `workers` runs at once of the largest of `policies` would not fit in the available RAM."""
    available = available_memory_bytes() if available is None else available
    if available is None or workers < 1 or not policies:
        return None
    need = workers * max(run_peak_gb(p) for p in policies)
    if need * 2**30 <= available:
        return None
    fits = int(available / 2**30 // max(run_peak_gb(p) for p in policies))
    return (f"--workers {workers} needs about {need:.1f} GiB at a run's peak ({max(run_peak_gb(p) for p in policies):.2f} GiB "
            f"per cpu run, docs/measurements.md) but {available / 2**30:.1f} GiB is available: {fits} worker(s) fit")


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None


def limit_malloc_arenas(arenas: int = MALLOC_ARENAS) -> bool:
    """Cap glibc's arenas (as MALLOC_ARENA_MAX would); call before threads start. False where not glibc."""
    libc = _libc()
    return bool(libc and libc.mallopt(_M_ARENA_MAX, arenas))


def release_freed_memory() -> None:
    """Hand the pages the allocator holds free back to the OS (after training, before an evaluation)."""
    libc = _libc()
    if libc is not None:
        libc.malloc_trim(0)


def reset_peak_rss() -> bool:
    """Restart the kernel's peak-RSS count of this process (Linux: `5 > /proc/self/clear_refs`), so that
    `peak_rss_bytes` measures what comes next; False where it cannot (then the peak is the process's)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return False
    return True


def peak_rss_bytes() -> int:
    """This process's peak resident set size since it started or since `reset_peak_rss`."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # the whole process's: KiB on Linux, bytes on macOS
    return int(peak if sys.platform == "darwin" else peak * 1024)
