"""mbabench.memory: the allocator settings, the peak-RSS measure and the sweep's workers-vs-RAM warning."""

from mbabench import memory


def test_peak_rss_is_measured_and_restarts():
    block = bytearray(64 * 2**20)  # touch 64 MB
    block[::4096] = b"x" * len(block[::4096])
    before = memory.peak_rss_bytes()
    assert before > 64 * 2**20
    del block
    memory.release_freed_memory()
    if memory.reset_peak_rss():
        assert memory.peak_rss_bytes() < before


def test_the_sweep_warns_only_when_the_workers_do_not_fit():
    gb = 2**30
    assert memory.workers_memory_warning({"dp3"}, 2, available=16 * gb) is None
    warning = memory.workers_memory_warning({"dp3", "dp3_mba"}, 8, available=8 * gb)
    assert warning and "--workers 8" in warning and "3 worker(s) fit" in warning


def test_limiting_the_arenas_is_harmless_to_call_again():
    on_glibc = memory._libc() is not None
    assert memory.limit_malloc_arenas() is on_glibc and memory.limit_malloc_arenas() is on_glibc
