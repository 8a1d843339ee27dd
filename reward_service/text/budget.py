"""A budget of new text encodings across requests: a token bucket per client.

The per-request caps (``limits.max_new_words_per_request`` ...) bound one request; sixty
requests of sixteen new words each stay within them and still keep the one model thread busy
encoding for minutes, while every normal request waits behind. Each client (its API key when
auth is on; everyone together otherwise) may add ``limits.max_new_texts_per_minute`` texts
per minute, in bursts of up to that many; past it the request is refused with 429 and a
``Retry-After`` that says when enough will be back, before anything is encoded.

The client is known only to the auth middleware, which sets :data:`client_key` for the
request's task; the service reads it where it encodes. At most :data:`MAX_CLIENTS` buckets are
kept (the least recently used go first): keys are bounded, but this state must never grow
with what clients send.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable
from contextvars import ContextVar

from ..errors import RateLimitedError

client_key: ContextVar[str | None] = ContextVar("client_key", default=None)
"""The authenticated client of the current request (a key digest), or ``None`` (auth off)."""

MAX_CLIENTS = 1024


class TextBudget:
    """``per_minute`` new texts per client per minute, refilled continuously.

    Args:
        per_minute: the rate, and the largest burst.
        clock: seconds, monotonic (tests pass a fake one).
    """

    def __init__(self, per_minute: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.per_minute = per_minute
        self.clock = clock
        self.buckets: OrderedDict[str | None, tuple[float, float]] = OrderedDict()

    def _tokens(self, client: str | None, now: float) -> float:
        tokens, since = self.buckets.get(client, (float(self.per_minute), now))
        return min(float(self.per_minute), tokens + (now - since) * self.per_minute / 60.0)

    def take(self, count: int, client: str | None = None) -> None:
        """Spend ``count`` encodings of ``client``'s budget, or refuse them all.

        Raises:
            RateLimitedError: fewer than ``count`` are left; ``retry_after_s`` is when enough
                will be (a request of more than the whole budget can never pass: it is told
                to split, by the per-request cap or here).
        """
        if count <= 0:
            return
        now = self.clock()
        tokens = self._tokens(client, now)
        if tokens < count:
            wait_s = (min(count, self.per_minute) - tokens) * 60.0 / self.per_minute
            raise RateLimitedError(
                f"{count} new texts would pass this client's budget of {self.per_minute} new "
                f"texts per minute ({tokens:.0f} left; limits.max_new_texts_per_minute): "
                f"retry in {math.ceil(wait_s)} s",
                retry_after_s=wait_s,
                details={"new": count, "left": int(tokens), "max": self.per_minute},
            )
        self.buckets[client] = (tokens - count, now)
        self.buckets.move_to_end(client)
        while len(self.buckets) > MAX_CLIENTS:
            self.buckets.popitem(last=False)
