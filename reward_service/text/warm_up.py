"""Warm-up progress: how far the default vocabulary's text ensembles are, for the log and /readyz.

A cold start computes one prompt ensemble per vocabulary word before the service is ready; on a
CPU with the full model that takes minutes. Without a word of progress a newcomer sees a server
that answers ``/readyz`` 503 and logs nothing, so :class:`WarmUpProgress` counts the words (on
the model thread), logs a line at INFO now and then — when another tenth of the words is done or
a few seconds have passed, never once per word — and gives ``/readyz`` a snapshot (on the event
loop) to put in its 503 body. One lock guards the counters: they are written by one thread and
read by another.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

__all__ = ["WarmUpProgress"]

log = logging.getLogger(__name__)

LOG_EVERY_S = 5.0
"""A progress line at most this often (seconds) when each tenth of the words takes longer."""

LOG_EVERY_FRACTION = 0.1
"""A progress line whenever another tenth of the words is done."""


class WarmUpProgress:
    """Words done out of a total, with an estimate of the time left.

    Args:
        clock: seconds, monotonic (tests pass their own to step through time).
        logger: where progress lines go (INFO).

    Example::

        progress = WarmUpProgress()
        engine.warm_up(on_progress=progress)  # called (done, total) on the model thread
        progress.snapshot()["done"]           # from any thread
    """

    def __init__(
        self, *, clock: Callable[[], float] = time.monotonic, logger: logging.Logger = log
    ) -> None:
        self._clock = clock
        self._log = logger
        self._lock = threading.Lock()
        self._done = 0
        self._total = 0
        self._started: float | None = None
        self._logged_at = 0.0
        self._logged_done = 0

    def __call__(self, done: int, total: int) -> None:
        """``done`` of ``total`` words are computed (or read from the disk cache); the first call
        (``done == 0``) starts the clock. Logs a progress line when one is due."""
        with self._lock:
            now = self._clock()
            if self._started is None or done == 0:
                self._started = self._logged_at = now
                self._logged_done = 0
            self._done, self._total = min(done, total), total
            step = max(1, round(total * LOG_EVERY_FRACTION))
            due = 0 < self._done < total and (
                self._done - self._logged_done >= step or now - self._logged_at >= LOG_EVERY_S
            )
            if due:
                self._logged_at, self._logged_done = now, self._done
            line = self._snapshot_locked(now)
        if done == 0:
            self._log.info("warm-up: computing the text ensembles of %d vocabulary words", total)
        elif due:
            eta = line["eta_s"]
            self._log.info(
                "warm-up: %d/%d words (%d%%), about %s s left",
                line["done"],
                line["total"],
                100 * line["done"] // max(1, line["total"]),
                "?" if eta is None else f"{eta:.0f}",
            )

    def snapshot(self) -> dict[str, Any]:
        """``{"done", "total", "elapsed_s", "eta_s"}`` now (``eta_s`` is ``None`` until a word is
        done: there is nothing to extrapolate from)."""
        with self._lock:
            return self._snapshot_locked(self._clock())

    def _snapshot_locked(self, now: float) -> dict[str, Any]:
        elapsed = 0.0 if self._started is None else now - self._started
        eta: float | None = None
        if self._done > 0:
            eta = round(elapsed / self._done * (self._total - self._done), 1)
        return {"done": self._done, "total": self._total, "elapsed_s": round(elapsed, 1),
                "eta_s": eta}  # fmt: skip
