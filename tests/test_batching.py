"""MicroBatcher with plain functions: mapping, flush rules, bounds, deadlines, failures, shutdown.

pytest-asyncio is not used: each test runs its own scenario with ``asyncio.run``.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, TypeVar

import pytest

from reward_service.batching import BatchTiming, MicroBatcher
from reward_service.errors import (
    InferenceError,
    InvalidInputError,
    NotReadyError,
    OverloadedError,
)

T = TypeVar("T")
# A max_wait no test may reach: what must not wait for it gets a small fraction of it to finish.
LONG_WAIT_S = 600.0


class Recorder:
    """A ``process`` function that records its batches and can be held inside a call."""

    def __init__(self, fn: Callable[[Any], Any] = lambda x: x, delay_s: float = 0.0) -> None:
        self.fn = fn
        self.delay_s = delay_s
        self.batches: list[list[Any]] = []
        self.threads: list[str] = []
        self.hold = threading.Event()
        self.hold.set()  # not holding unless a test clears it
        self.entered = threading.Event()

    def __call__(self, items: list[Any]) -> list[Any]:
        self.batches.append(list(items))
        self.threads.append(threading.current_thread().name)
        self.entered.set()
        assert self.hold.wait(timeout=10), "test forgot to release the batcher"
        if self.delay_s:
            time.sleep(self.delay_s)
        return [self.fn(item) for item in items]

    @property
    def seen(self) -> list[Any]:
        return [item for batch in self.batches for item in batch]


def run(scenario: Callable[[], Awaitable[T]]) -> T:
    return asyncio.run(scenario())  # type: ignore[arg-type]


async def started(batcher: MicroBatcher[Any, Any]) -> MicroBatcher[Any, Any]:
    await batcher.start()
    return batcher


async def wait_entered(recorder: Recorder) -> None:
    """Wait (without blocking the loop) until the worker is inside ``process``."""
    assert await asyncio.to_thread(recorder.entered.wait, 5)


def results_of(outcomes: Sequence[Any]) -> list[Any]:
    return [result for result, _timing in outcomes]


# ---------------------------------------------------------------------------- mapping


def test_batcher_results_map_to_their_submitters():
    recorder = Recorder(lambda x: x * 10)

    async def scenario() -> list[Any]:
        batcher = await started(MicroBatcher(recorder, max_batch_size=8, max_wait_ms=5))
        try:
            return results_of(await asyncio.gather(*(batcher.submit(i) for i in range(50))))
        finally:
            await batcher.stop()

    assert run(scenario) == [i * 10 for i in range(50)]
    assert recorder.seen == list(range(50))  # FIFO: process sees items in submit order
    assert all(1 <= len(batch) <= 8 for batch in recorder.batches)
    assert len(recorder.batches) < 50  # concurrent submits were actually merged


def test_batcher_flushes_on_size_without_waiting():
    recorder = Recorder()

    async def scenario() -> list[BatchTiming]:
        batcher = await started(
            MicroBatcher(recorder, max_batch_size=4, max_wait_ms=LONG_WAIT_S * 1000)
        )
        try:
            # A full batch runs at once: waiting out max_wait would end in TimeoutError here.
            outcomes = await asyncio.wait_for(
                asyncio.gather(*(batcher.submit(i) for i in range(4))), timeout=LONG_WAIT_S / 20
            )
            return [timing for _, timing in outcomes]
        finally:
            await batcher.stop()

    timings = run(scenario)
    assert recorder.batches == [[0, 1, 2, 3]]
    assert {timing.batch_units for timing in timings} == {4}


def test_batcher_flushes_lone_item_after_max_wait():
    recorder = Recorder()

    async def scenario() -> tuple[float, BatchTiming]:
        batcher = await started(MicroBatcher(recorder, max_batch_size=8, max_wait_ms=100))
        try:
            begin = time.monotonic()
            result, timing = await batcher.submit("alone")
            assert result == "alone"
            return time.monotonic() - begin, timing
        finally:
            await batcher.stop()

    elapsed, timing = run(scenario)
    # it waited max_wait for company (lower bounds hold under any load), then ran alone
    assert elapsed >= 0.09
    assert 0.09 <= timing.queue_s <= elapsed
    assert timing.batch_units == 1


def test_batcher_lone_caller_pays_max_wait_only_before_the_first_batch():
    """After one batch the batcher knows a single caller is active and stops waiting for more."""
    recorder = Recorder()

    async def scenario() -> list[BatchTiming]:
        batcher = await started(MicroBatcher(recorder, max_batch_size=8, max_wait_ms=1500))
        try:
            return [(await batcher.submit(i))[1] for i in range(3)]
        finally:
            await batcher.stop()

    timings = run(scenario)
    assert timings[0].queue_s >= 1.4  # nothing known yet: the first batch waits max_wait
    # the later ones skip the wait: a small fraction of max_wait even on a loaded machine
    assert all(timing.queue_s < timings[0].queue_s / 3 for timing in timings[1:])
    assert recorder.batches == [[0], [1], [2]]


def test_batcher_merges_a_cohort_split_by_a_long_batch():
    """Callers that queued behind a running batch wait for the ones in it to come back.

    4 callers are in a batch that runs longer than max_wait while 2 more queue behind it. The
    next batch then expects all 6 (the most that were waiting at once) and gathers them, instead
    of running the 2 alone and leaving the callers split into a large and a small cohort.
    """
    recorder = Recorder()

    async def scenario() -> None:
        batcher = await started(MicroBatcher(recorder, max_batch_size=16, max_wait_ms=150))

        async def caller(name: str, rounds: int) -> None:
            for round_ in range(rounds):
                await batcher.submit(f"{name}{round_}")

        try:
            recorder.hold.clear()
            first = [asyncio.create_task(caller(f"a{i}-", 2)) for i in range(4)]
            await wait_entered(recorder)  # the 4 are in a batch, held there
            late = [asyncio.create_task(caller(f"b{i}-", 1)) for i in range(2)]
            await asyncio.sleep(0.3)  # longer than max_wait: the 2 have waited long enough alone
            recorder.hold.set()
            await asyncio.wait_for(asyncio.gather(*first, *late), timeout=10)
        finally:
            await batcher.stop()

    run(scenario)
    assert [len(batch) for batch in recorder.batches] == [4, 6]
    assert sorted(recorder.batches[1]) == ["a0-1", "a1-1", "a2-1", "a3-1", "b0-0", "b1-0"]


def test_batcher_size_of_units_respected():
    recorder = Recorder()
    sizes = [3, 3, 3, 3, 3, 10, 3]

    async def scenario() -> None:
        batcher = await started(
            MicroBatcher(recorder, max_batch_size=8, max_wait_ms=20, max_queue_size=64, size_of=len)
        )
        try:
            items = [f"{i}" * size for i, size in enumerate(sizes)]
            outcomes = await asyncio.gather(*(batcher.submit(item) for item in items))
            assert results_of(outcomes) == items
            for item, timing in outcomes:
                batch = next(b for b in recorder.batches if item in b)
                assert timing.batch_units == sum(len(x) for x in batch)
        finally:
            await batcher.stop()

    run(scenario)
    assert [len(x) for x in recorder.seen] == sizes
    for batch in recorder.batches:
        units = sum(len(item) for item in batch)
        assert units <= 8 or len(batch) == 1, recorder.batches
        if any(len(item) == 3 for item in batch):
            assert len(batch) <= 2
    assert ["5" * 10] in recorder.batches  # the oversized item ran alone


# ---------------------------------------------------------------------------- bounds


def test_batcher_queue_full_rejects_immediately():
    recorder = Recorder()
    recorder.hold.clear()

    async def scenario() -> None:
        batcher = await started(
            MicroBatcher(
                recorder, max_batch_size=2, max_wait_ms=0, max_queue_size=4, retry_after_s=2.5
            )
        )
        try:
            first = asyncio.create_task(batcher.submit("running"))
            await wait_entered(recorder)  # "running" left the queue and holds the worker
            queued = [asyncio.create_task(batcher.submit(i)) for i in range(4)]
            await asyncio.sleep(0.01)
            assert batcher.queued_units == 4
            with pytest.raises(OverloadedError) as info:  # a hang would end in TimeoutError
                await asyncio.wait_for(batcher.submit("one too many"), timeout=LONG_WAIT_S / 20)
            # rejected while the worker is still held: it did not wait for room in the queue
            assert not recorder.hold.is_set() and not any(task.done() for task in queued)
            assert info.value.retry_after_s == 2.5
            assert info.value.code == "overloaded"
            assert batcher.stats.rejected == 1
            recorder.hold.set()
            assert results_of(await asyncio.gather(first, *queued)) == ["running", 0, 1, 2, 3]
        finally:
            recorder.hold.set()
            await batcher.stop()

    run(scenario)
    assert "one too many" not in recorder.seen


def test_batcher_oversized_item_accepted_when_queue_empty():
    recorder = Recorder()

    async def scenario() -> Any:
        batcher = await started(
            MicroBatcher(recorder, max_batch_size=2, max_queue_size=4, size_of=len)
        )
        try:
            return (await batcher.submit("x" * 10))[0]
        finally:
            await batcher.stop()

    assert run(scenario) == "x" * 10


def test_batcher_deadline_passed_while_queued_is_never_processed():
    recorder = Recorder()
    recorder.hold.clear()

    async def scenario() -> None:
        batcher = await started(MicroBatcher(recorder, max_batch_size=1, max_wait_ms=0))
        try:
            first = asyncio.create_task(batcher.submit("running"))
            await wait_entered(recorder)
            late = asyncio.create_task(batcher.submit("late", timeout_s=0.05))
            patient = asyncio.create_task(batcher.submit("patient", timeout_s=30))
            await asyncio.sleep(0.2)
            recorder.hold.set()
            with pytest.raises(OverloadedError, match="deadline"):
                await late
            assert (await first)[0] == "running"
            assert (await patient)[0] == "patient"
            assert batcher.stats.expired == 1
        finally:
            recorder.hold.set()
            await batcher.stop()

    run(scenario)
    assert "late" not in recorder.seen
    assert recorder.seen == ["running", "patient"]


def test_batcher_cancelled_submitter_is_skipped():
    recorder = Recorder()
    recorder.hold.clear()

    async def scenario() -> None:
        batcher = await started(MicroBatcher(recorder, max_batch_size=1, max_wait_ms=0))
        try:
            first = asyncio.create_task(batcher.submit("running"))
            await wait_entered(recorder)
            gone = asyncio.create_task(batcher.submit("gone"))
            after = asyncio.create_task(batcher.submit("after"))
            await asyncio.sleep(0.01)
            gone.cancel()
            with pytest.raises(asyncio.CancelledError):
                await gone
            recorder.hold.set()
            assert (await first)[0] == "running"
            assert (await after)[0] == "after"
            assert batcher.in_flight == 0
            assert batcher.queued_units == 0
        finally:
            recorder.hold.set()
            await batcher.stop()

    run(scenario)
    assert recorder.seen == ["running", "after"]


# --------------------------------------------------------------------------- failures


def test_batcher_failure_fails_only_its_batch():
    def process(items: list[str]) -> list[str]:
        if "bad" in items:
            raise ValueError("boom")
        return [item.upper() for item in items]

    async def scenario() -> list[Any]:
        batcher = await started(MicroBatcher(process, max_batch_size=2, max_wait_ms=50))
        try:
            outcomes = await asyncio.gather(
                *(batcher.submit(item) for item in ["bad", "x", "y", "z"]),
                return_exceptions=True,
            )
            later = await batcher.submit("w")  # the batcher is still healthy
            assert later[0] == "W"
            assert batcher.stats.failed_batches == 1
            assert batcher.stats.batches == 2
            return outcomes
        finally:
            await batcher.stop()

    outcomes = run(scenario)
    assert all(isinstance(outcome, InferenceError) for outcome in outcomes[:2]), outcomes
    assert outcomes[0].code == "inference_failed"
    assert [result for result, _ in outcomes[2:]] == ["Y", "Z"]


def test_batcher_domain_error_passes_through_unchanged():
    error = InvalidInputError("frame 3 is empty", details={"index": 3})

    def process(items: list[int]) -> list[int]:
        raise error

    async def scenario() -> BaseException:
        batcher = await started(MicroBatcher(process, max_batch_size=4))
        try:
            outcomes = await asyncio.gather(
                batcher.submit(1), batcher.submit(2), return_exceptions=True
            )
            assert outcomes[0] is outcomes[1]
            return outcomes[0]
        finally:
            await batcher.stop()

    assert run(scenario) is error


def test_batcher_wrong_result_count_is_inference_error():
    async def scenario() -> None:
        batcher = await started(MicroBatcher(lambda items: items[:-1], max_batch_size=4))
        try:
            with pytest.raises(InferenceError):
                await batcher.submit(1)
        finally:
            await batcher.stop()

    run(scenario)


# --------------------------------------------------------------------- life cycle


def test_batcher_submit_before_start_and_after_stop_not_ready():
    async def scenario() -> None:
        batcher: MicroBatcher[int, int] = MicroBatcher(lambda items: items)
        with pytest.raises(NotReadyError):
            await batcher.submit(1)
        await batcher.start()
        assert (await batcher.submit(1))[0] == 1
        await batcher.stop()
        with pytest.raises(NotReadyError) as info:
            await batcher.submit(2)
        assert info.value.code == "not_ready"

    run(scenario)


def test_batcher_stop_drains_queued_items():
    recorder = Recorder(lambda x: -x, delay_s=0.03)

    async def scenario() -> list[Any]:
        batcher = await started(MicroBatcher(recorder, max_batch_size=2, max_wait_ms=1))
        tasks = [asyncio.create_task(batcher.submit(i)) for i in range(7)]
        await asyncio.sleep(0)  # let every submit enqueue
        assert batcher.in_flight == 7
        await batcher.stop(drain_timeout_s=10)
        assert all(task.done() for task in tasks)
        return results_of([task.result() for task in tasks])

    assert run(scenario) == [-i for i in range(7)]
    assert sorted(recorder.seen) == list(range(7))


def test_batcher_process_runs_in_model_thread():
    recorder = Recorder()

    async def scenario() -> None:
        batcher = await started(MicroBatcher(recorder, max_batch_size=2))
        try:
            await asyncio.gather(*(batcher.submit(i) for i in range(5)))
        finally:
            await batcher.stop()

    run(scenario)
    assert recorder.threads
    assert all(name.startswith("model") for name in recorder.threads), recorder.threads
    assert threading.main_thread().name not in recorder.threads


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_batch_size": 0},
        {"max_batch_size": 8, "max_queue_size": 4},
        {"max_wait_ms": -1},
    ],
)
def test_batcher_constructor_validation(kwargs):
    with pytest.raises(ValueError):
        MicroBatcher(lambda items: items, **kwargs)


def test_batcher_timing_and_stats_are_sane():
    recorder = Recorder(delay_s=0.05)
    observed: list[tuple[int, float]] = []

    async def scenario() -> list[BatchTiming]:
        batcher = await started(
            MicroBatcher(
                recorder,
                max_batch_size=3,
                max_wait_ms=20,
                size_of=len,
                on_batch=lambda units, seconds: observed.append((units, seconds)),
            )
        )
        try:
            outcomes = await asyncio.gather(*(batcher.submit("ab") for _ in range(3)))
            stats = batcher.stats
            assert (stats.batches, stats.items, stats.units) == (3, 3, 6)
            assert stats.busy_seconds >= 0.15 - 0.01
            assert stats.last_batch_units == 2
            return [timing for _, timing in outcomes]
        finally:
            await batcher.stop()

    timings = run(scenario)
    for timing in timings:
        assert timing.queue_s >= 0.0
        assert timing.model_s >= 0.05 - 0.005  # the 50 ms sleep in process, once per batch
        assert timing.batch_units == 2
    # the third item waited for the first two batches to run
    assert timings[2].queue_s >= timings[0].queue_s + 0.09
    assert len(observed) == 3
    assert all(units == 2 and seconds >= 0.045 for units, seconds in observed)
