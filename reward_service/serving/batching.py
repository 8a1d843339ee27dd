"""A generic cross-request micro-batcher: bounded queue, max batch size, max wait, one worker.

Concurrent requests are merged so the model sees one call of up to ``max_batch_size`` units (frames)
instead of many small ones. The model function runs in a dedicated worker thread, so the event
loop keeps serving health checks and decoding while it computes. Everything is bounded:

* the queue holds at most ``max_queue_size`` units; beyond that :meth:`MicroBatcher.submit` fails at
  once with :class:`~reward_service.errors.OverloadedError` (HTTP 503 + Retry-After) instead of
  queueing without limit;
* each item has a deadline; an item still queued past it is answered with ``OverloadedError`` and
  never computed, and an item whose caller went away (cancelled future) is skipped.

It knows nothing of models: it batches any ``process(items) -> results`` callable, so it is tested
with plain lambdas. When a batch starts is policy, not mechanism: a :class:`BatchPolicy` decides
how long the next batch waits for more items (:class:`CohortPolicy`, the default, waits for the
callers that were active together last time); the batcher keeps the queue, its bounds, the
lifecycle and the stats.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

from ..errors import InferenceError, NotReadyError, OverloadedError, RewardServiceError
from ..options import (
    DEFAULT_MAX_BATCH_FRAMES,
    DEFAULT_MAX_QUEUE_FRAMES,
    DEFAULT_MAX_WAIT_MS,
    RETRY_AFTER_S,
)

log = logging.getLogger(__name__)

ItemT = TypeVar("ItemT")
ResultT = TypeVar("ResultT")


@dataclass
class BatcherStats:
    """Counters the metrics endpoint reads."""

    batches: int = 0
    items: int = 0
    units: int = 0
    rejected: int = 0
    expired: int = 0
    failed_batches: int = 0
    last_batch_units: int = 0
    busy_seconds: float = 0.0


@dataclass(frozen=True)
class QueueState:
    """What a :class:`BatchPolicy` sees when the next batch could start (times on the batcher's
    clock, seconds).

    Attributes:
        items: callers queued.
        units: their units (frames).
        max_units: the batcher's ``max_batch_size``: a batch never holds more.
        first_enqueued: when the oldest queued item arrived.
        idle_since: when the last batch finished (0 before the first).
    """

    items: int
    units: int
    max_units: int
    first_enqueued: float
    idle_since: float


class BatchPolicy(Protocol):
    """When the next batch starts: the batcher asks :meth:`flush_at` whenever the queue changes
    (and when the wait it was given ends) and tells :meth:`batch_done` after each batch."""

    def flush_at(self, queue: QueueState) -> float:
        """The clock time until which the next batch waits for more items; at or before now
        (``-inf`` included): start it now with what is queued."""
        ...

    def batch_done(self, cohort: int) -> None:
        """A batch ran; ``cohort`` callers were in flight at once while it ran (those in it
        plus those that queued behind it)."""
        ...


class CohortPolicy:
    """Wait up to ``max_wait_ms`` for the expected cohort, never for more (the default policy).

    The cohort is the most callers that were waiting at once while the previous batch ran
    (those in it plus those queued behind it). A batch waits only while it is smaller than that
    cohort and not full, and at most ``max_wait`` from when it could first have started (so
    items that queued behind the previous batch wait for the rest of their cohort too). A lone
    caller never pays ``max_wait`` after the first batch; N callers in lockstep are gathered
    into one batch. Expecting only the last batch's size instead lets N callers split for good
    into a large and a small alternating cohort (the first few to come back start a batch, the
    rest queue behind it, and so on): half-size batches, measurably slower per frame.

    Args:
        max_wait_ms: the longest a batch waits for its cohort.
    """

    def __init__(self, max_wait_ms: float = DEFAULT_MAX_WAIT_MS) -> None:
        if max_wait_ms < 0:
            raise ValueError("max_wait_ms must be >= 0")
        self.max_wait_s = max_wait_ms / 1000.0
        self.expected_items: int | None = None  # until a batch has run: wait the full max_wait

    def flush_at(self, queue: QueueState) -> float:
        if queue.units >= queue.max_units:
            return -math.inf  # full
        if self.expected_items is not None and queue.items >= self.expected_items:
            return -math.inf  # the whole cohort is here
        return max(queue.first_enqueued, queue.idle_since) + self.max_wait_s

    def batch_done(self, cohort: int) -> None:
        self.expected_items = max(1, cohort)


@dataclass
class _Pending(Generic[ItemT, ResultT]):
    item: ItemT
    size: int
    future: asyncio.Future[ResultT]
    enqueued: float
    deadline: float
    started: float = field(default=0.0)
    finished: float = field(default=0.0)
    batch_units: int = field(default=0)


@dataclass(frozen=True)
class BatchTiming:
    """How long an item waited in the queue and how long its batch took (seconds)."""

    queue_s: float
    model_s: float
    batch_units: int


class MicroBatcher(Generic[ItemT, ResultT]):
    """Merge concurrent ``submit`` calls into batched ``process`` calls.

    Args:
        process: called in the worker thread with a list of items; returns one result per item,
            in order. An exception fails every item of that batch (and only those).
        max_batch_size: units per call (a single item larger than this runs alone).
        max_wait_ms: the default policy's longest wait (:class:`CohortPolicy`); ignored when
            ``policy`` is given.
        max_queue_size: units allowed to wait; more → ``OverloadedError``.
        size_of: units of an item (frames of a request); default 1.
        on_batch: optional callback ``(units, seconds)`` after each batch, for metrics.
        executor: where ``process`` runs (default: a thread of its own). Pass the executor that
            owns the model when other model work must share its one thread.
        clock: seconds for waits, deadlines and timings (a fake one in tests, so they need no
            sleeping and no wall-clock thresholds); the shutdown drain stays on real time.
        policy: when a batch starts (:class:`BatchPolicy`; default
            ``CohortPolicy(max_wait_ms)``).

    Example:
        >>> async def demo():
        ...     batcher = MicroBatcher(lambda xs: [x * 2 for x in xs], max_batch_size=8)
        ...     await batcher.start()
        ...     results = await asyncio.gather(*(batcher.submit(i) for i in range(3)))
        ...     await batcher.stop()
        ...     return [r for r, _ in results]
        >>> asyncio.run(demo())
        [0, 2, 4]
    """

    def __init__(
        self,
        process: Callable[[list[ItemT]], Sequence[ResultT]],
        *,
        max_batch_size: int = DEFAULT_MAX_BATCH_FRAMES,
        max_wait_ms: float = DEFAULT_MAX_WAIT_MS,
        max_queue_size: int = DEFAULT_MAX_QUEUE_FRAMES,
        size_of: Callable[[ItemT], int] = lambda _item: 1,
        on_batch: Callable[[int, float], None] | None = None,
        retry_after_s: float = RETRY_AFTER_S,
        executor: Executor | None = None,
        clock: Callable[[], float] = time.monotonic,
        policy: BatchPolicy | None = None,
    ) -> None:
        if max_batch_size < 1:
            raise ValueError("max_batch_size must be >= 1")
        if max_queue_size < max_batch_size:
            raise ValueError("max_queue_size must be >= max_batch_size")
        self._process = process
        self._clock = clock
        self.policy: BatchPolicy = policy if policy is not None else CohortPolicy(max_wait_ms)
        self.max_batch_size = max_batch_size
        self.max_queue_size = max_queue_size
        self._size_of = size_of
        self._on_batch = on_batch
        self._retry_after_s = retry_after_s
        self._queue: deque[_Pending[ItemT, ResultT]] = deque()
        self._queued_units = 0
        self._wakeup: asyncio.Event | None = None
        self._worker: asyncio.Task[None] | None = None
        self._executor: Executor | None = executor
        self._owns_executor = executor is None
        self._accepting = False
        self._in_flight = 0
        self._peak_in_flight = 0  # most callers waiting at once while the current batch ran
        self._idle_since = 0.0  # when the last batch finished
        self.stats = BatcherStats()

    @property
    def queued_units(self) -> int:
        """Units waiting (not yet handed to the model)."""
        return self._queued_units

    @property
    def in_flight(self) -> int:
        """Items submitted and not yet answered (queued or computing)."""
        return self._in_flight

    async def start(self) -> None:
        """Start the worker; call from the event loop that will submit."""
        if self._worker is not None:
            return
        self._wakeup = asyncio.Event()
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="model")
        self._accepting = True
        self._worker = asyncio.create_task(self._run(), name="micro-batcher")

    async def stop(self, *, drain_timeout_s: float = 30.0) -> None:
        """Stop accepting, finish what is queued (up to the timeout), then stop the worker."""
        self._accepting = False
        deadline = time.monotonic() + drain_timeout_s
        while self._in_flight and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        if self._worker is not None:
            self._worker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._worker
            self._worker = None
        for pending in self._queue:
            if not pending.future.done():
                pending.future.set_exception(NotReadyError("the service is shutting down"))
        self._queue.clear()
        self._queued_units = 0
        if self._executor is not None and self._owns_executor:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    async def submit(
        self, item: ItemT, *, timeout_s: float | None = None
    ) -> tuple[ResultT, BatchTiming]:
        """Queue ``item`` and wait for its result (and how long it waited and ran).

        Raises:
            OverloadedError: the queue is full, or the deadline passed while queued.
            NotReadyError: the batcher is stopped or stopping.
        """
        if not self._accepting or self._wakeup is None:
            raise NotReadyError("the service is not accepting work (starting or shutting down)")
        size = max(1, int(self._size_of(item)))
        if self._queued_units and self._queued_units + size > self.max_queue_size:
            self.stats.rejected += 1
            raise OverloadedError(
                f"queue full ({self._queued_units} frames waiting, limit {self.max_queue_size})",
                retry_after_s=self._retry_after_s,
            )
        loop = asyncio.get_running_loop()
        now = self._clock()
        deadline = now + timeout_s if timeout_s is not None else float("inf")
        pending: _Pending[ItemT, ResultT] = _Pending(
            item, size, loop.create_future(), now, deadline
        )
        self._queue.append(pending)
        self._queued_units += size
        self._in_flight += 1
        self._peak_in_flight = max(self._peak_in_flight, self._in_flight)
        self._wakeup.set()
        try:
            result = await pending.future
        finally:
            self._in_flight -= 1
        return result, BatchTiming(
            queue_s=pending.started - pending.enqueued,
            model_s=pending.finished - pending.started,
            batch_units=pending.batch_units,
        )

    def _take_batch(self) -> list[_Pending[ItemT, ResultT]]:
        """Pop the next batch: oldest first, up to max_batch_size units (at least one item)."""
        batch: list[_Pending[ItemT, ResultT]] = []
        units = 0
        now = self._clock()
        while self._queue:
            pending = self._queue[0]
            if pending.future.done():  # caller gone (cancelled): drop silently
                self._queue.popleft()
                self._queued_units -= pending.size
                continue
            if now > pending.deadline:
                self._queue.popleft()
                self._queued_units -= pending.size
                self.stats.expired += 1
                pending.future.set_exception(
                    OverloadedError(
                        "request deadline passed while waiting in the queue",
                        retry_after_s=self._retry_after_s,
                    )
                )
                continue
            if batch and units + pending.size > self.max_batch_size:
                break
            self._queue.popleft()
            self._queued_units -= pending.size
            pending.started = now
            batch.append(pending)
            units += pending.size
        return batch

    def _flush_at(self) -> float:
        """The policy's answer for the queue as it is now (not empty)."""
        state = QueueState(
            items=len(self._queue),
            units=self._queued_units,
            max_units=self.max_batch_size,
            first_enqueued=self._queue[0].enqueued,
            idle_since=self._idle_since,
        )
        return self.policy.flush_at(state)

    async def _run(self) -> None:
        assert self._wakeup is not None
        loop = asyncio.get_running_loop()
        while True:
            if not self._queue:
                self._wakeup.clear()
                await self._wakeup.wait()
                continue
            wait = self._flush_at() - self._clock()
            if wait > 0:
                self._wakeup.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wakeup.wait(), timeout=wait)
                if self._queue and self._flush_at() > self._clock():
                    continue  # more came, or the wait ended early: ask the policy again
            batch = self._take_batch()
            if batch:
                await self._run_batch(loop, batch)

    async def _run_batch(
        self, loop: asyncio.AbstractEventLoop, batch: list[_Pending[ItemT, ResultT]]
    ) -> None:
        units = sum(p.size for p in batch)
        started = self._clock()
        self._peak_in_flight = self._in_flight
        try:
            results = await loop.run_in_executor(
                self._executor, self._process, [p.item for p in batch]
            )
            if len(results) != len(batch):
                raise InferenceError(f"model returned {len(results)} results for {len(batch)}")
        except Exception as exc:
            self.stats.failed_batches += 1
            log.exception("model batch of %d items failed", len(batch))
            error = (
                exc
                if isinstance(exc, RewardServiceError)
                else InferenceError("the model failed on this batch; the request can be retried")
            )
            for pending in batch:
                if not pending.future.done():
                    pending.future.set_exception(error)
            return
        finally:
            finished = self._idle_since = self._clock()
            elapsed = finished - started
            self.stats.busy_seconds += elapsed
            self.stats.last_batch_units = units
            for pending in batch:
                pending.finished, pending.batch_units = finished, units
        self.policy.batch_done(self._peak_in_flight)
        self.stats.batches += 1
        self.stats.items += len(batch)
        self.stats.units += units
        if self._on_batch is not None:
            self._on_batch(units, elapsed)
        for pending, result in zip(batch, results, strict=True):
            if not pending.future.done():
                pending.future.set_result(result)
