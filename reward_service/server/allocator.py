"""Give the C allocator's free memory back to the system (issue 26 item 9).

Building a large answer or parsing a large body allocates many medium-sized blocks (strings of
a frame's JSON, list arrays, decoded rows) from glibc's heaps, on whichever thread does the work.
Freed, they stay in those heaps: glibc returns memory to the system only from the top of a
heap, and the live blocks in between keep the rest. Measured on a real server (tiny model) after
three 10 MB JSON answers: 159 MB of the heaps free but resident, and ``malloc_trim`` gave 118
MB of RSS back at once. Without it the service kept its high-water mark after every burst of
hostile (or merely large) requests; that is what grew over an hour of attacks.

:class:`AllocatorTrimmer` reads how much is free in the heaps (``mallinfo2``) every
``check_s`` and trims when it passes ``max_free_bytes``, so what the heaps keep is bounded by
that, not by the largest burst. On a C library other than glibc it does nothing.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import logging
from typing import Any

log = logging.getLogger("reward_service")


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in (
            "arena",
            "ordblks",
            "smblks",
            "hblks",
            "hblkhd",
            "usmblks",
            "fsmblks",
            "uordblks",
            "fordblks",
            "keepcost",
        )
    ]


def _glibc() -> Any | None:
    """glibc with ``mallinfo2`` (2.33 and later), or ``None``."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallinfo2.restype = _MallInfo2
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        return libc
    except (OSError, AttributeError):
        return None


class AllocatorTrimmer:
    """Trim glibc's heaps whenever more than ``max_free_bytes`` of them is free.

    Args:
        max_free_bytes: free heap bytes kept resident before a trim.
        check_s: how often the free bytes are read (a read takes microseconds, a trim of a few
            hundred MB some milliseconds, on a worker thread).
    """

    def __init__(self, max_free_bytes: int, check_s: float) -> None:
        self.max_free_bytes = max_free_bytes
        self.check_s = check_s
        self.libc = _glibc()
        self.trims = 0

    def free_bytes(self) -> int | None:
        """Bytes free in the heaps (``fordblks``), or ``None`` without glibc."""
        return None if self.libc is None else int(self.libc.mallinfo2().fordblks)

    def trim_if_needed(self) -> bool:
        """Trim when the heaps hold more free bytes than allowed; whether it trimmed.

        A trim hands the free pages back but the blocks stay free in the heaps' books, so the
        heaps may read over the bound again at the next check and be trimmed again: a few
        milliseconds of CPU for pages already returned, every ``check_s`` at most.
        """
        free = self.free_bytes()
        if self.libc is None or free is None or free <= self.max_free_bytes:
            return False
        self.libc.malloc_trim(0)
        self.trims += 1
        log.debug("malloc_trim: %d MB were free in the heaps", free >> 20)
        return True

    async def run(self) -> None:
        """Check every ``check_s`` until cancelled (the app's lifespan owns the task)."""
        if self.libc is None:
            return
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(self.check_s)
            await loop.run_in_executor(None, self.trim_if_needed)
