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
import resource
import sys

MALLOC_ARENAS = 2  # glibc's M_ARENA_MAX for a mbabench process (measured: 0.2 GB less at import than glibc's default)
_M_ARENA_MAX = -8  # mallopt's parameter number (glibc malloc.h)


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


def peak_rss_bytes() -> int:
    """This process's peak resident set size so far (Linux reports it in KiB, macOS in bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)
