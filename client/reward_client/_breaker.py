"""A circuit breaker for degraded mode: one exhausted retry budget, then fail fast until a probe.

Without it every step of an outage waits out the whole retry budget, so minutes of outage stall
training at one step per budget. Open, the breaker answers "missing" without a request for
``cooldown_s``; then ONE request (a single attempt) probes: success closes it, failure opens it
for another cooldown. The clock is injectable so tests need no sleeping.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum


class Gate(Enum):
    CALL = "call"  # closed: a normal request with the full retry budget
    PROBE = "probe"  # open, cooldown over: one single-attempt request
    REJECT = "reject"  # open, cooling down: no request


@dataclass(frozen=True)
class Outage:
    """What one outage cost: its length, the steps left without a reward, the probes sent."""

    seconds: float
    missing_steps: int
    probes: int


class CircuitBreaker:
    """Closed → (a call fails) → open for ``cooldown_s`` → probe → closed, or open again."""

    def __init__(self, cooldown_s: float = 5.0, clock: Callable[[], float] = time.monotonic):
        if cooldown_s < 0:
            raise ValueError("cooldown_s must be >= 0")
        self.cooldown_s = cooldown_s
        self.clock = clock
        self.started_at: float | None = None  # when the current outage began; None = closed
        self._retry_at = 0.0
        self._missing_steps = 0
        self._probes = 0

    @property
    def is_open(self) -> bool:
        return self.started_at is not None

    def gate(self) -> Gate:
        """What the next step may send."""
        if self.started_at is None:
            return Gate.CALL
        if self.clock() >= self._retry_at:
            self._probes += 1
            return Gate.PROBE
        return Gate.REJECT

    def missing(self, step: bool = True) -> bool:
        """Record a call without an answer (failed call, failed probe or rejected); True when it
        opened a new outage. ``step=False``: no step's reward depended on it (an env reset's
        frames), so the outage's count of steps without a reward does not grow."""
        now = self.clock()
        opened = self.started_at is None
        if opened:
            self.started_at, self._missing_steps, self._probes = now, 0, 0
        self._missing_steps += int(step)
        if opened or now >= self._retry_at:  # a failed call or probe: cool down again
            self._retry_at = now + self.cooldown_s
        return opened

    def answered(self) -> Outage | None:
        """Record an answer; the outage it ended, if any."""
        if self.started_at is None:
            return None
        outage = Outage(self.clock() - self.started_at, self._missing_steps, self._probes)
        self.started_at = None
        return outage

    def missing_s(self) -> float:
        """Seconds since the current outage began (0.0 when closed)."""
        return 0.0 if self.started_at is None else self.clock() - self.started_at
