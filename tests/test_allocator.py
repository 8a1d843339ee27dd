"""The allocator trimmer on this process's own heaps: freed medium blocks that glibc keeps
resident are handed back once they pass the bound, and only then."""

from __future__ import annotations

from pathlib import Path

import pytest

from reward_service.server.allocator import AllocatorTrimmer

MB = 1 << 20


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_allocator_trimmer_returns_freed_heap_blocks_past_its_bound():
    trimmer = AllocatorTrimmer(max_free_bytes=64 * MB, check_s=1.0)
    if trimmer.free_bytes() is None:
        pytest.skip("not glibc")
    trimmer.libc.malloc_trim(0)  # start from trimmed heaps
    kept, freed = [], []
    for i in range(150_000):  # ~150 MB of 1 kB blocks (below the mmap threshold: in the heap)
        freed.append(bytearray(1000))
        if i % 64 == 0:
            kept.append(bytearray(600))  # a live block every 64 kB pins the heap in between
    del freed
    free = trimmer.free_bytes()
    assert free is not None and free > 100 * MB, free
    assert not AllocatorTrimmer(max_free_bytes=free + MB, check_s=1.0).trim_if_needed()
    held = rss_mb()
    assert trimmer.trim_if_needed() and trimmer.trims == 1
    released = held - rss_mb()
    assert released > 100, (held, released)
    assert len(kept) > 2000
