"""MicroBatcher with plain functions: mapping, flush rules, bounds, deadlines, failures, shutdown,
and its batch policy (the default cohort policy with plain numbers, another one of lambdas).

pytest-asyncio is not used: each test runs its own scenario with ``asyncio.run``.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Awaitable, Callable, Sequence
from types import SimpleNamespace
from typing import Any, TypeVar

import pytest

from reward_service.errors import (
    InferenceError,
    InvalidInputError,
    NotReadyError,
    OverloadedError,
)
from reward_service.serving.batching import BatchTiming, CohortPolicy, MicroBatcher, QueueState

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


class FakeClock:
    """The batcher's clock, moved only by the test (or by ``process``, to play its duration).

    The batcher still waits on the event loop for real, ``flush_at - clock()`` seconds at a
    time, and decides again when that wait ends: a wait this clock has not reached never
    flushes however long the machine takes, and one it has passed flushes at the next check.
    So a test checks "not before max_wait" and "at max_wait" without timing anything.
    """

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


async def settle(seconds: float = 0.25) -> None:
    """Let the batcher re-check (several of its real waits) with the fake clock held still."""
    await asyncio.sleep(seconds)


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
    recorder, clock = Recorder(), FakeClock()

    async def scenario() -> BatchTiming:
        batcher = await started(
            MicroBatcher(recorder, max_batch_size=8, max_wait_ms=50, clock=clock)
        )
        try:
            submitted_at = clock.now
            task = asyncio.create_task(batcher.submit("alone"))
            await asyncio.sleep(0)  # it is queued at submitted_at
            clock.now = submitted_at + 0.045
            await settle()
            assert recorder.batches == [] and not task.done()  # still waiting for company
            clock.now = submitted_at + 0.05  # max_wait, exactly
            result, timing = await asyncio.wait_for(task, timeout=LONG_WAIT_S / 20)
            assert result == "alone"
            return timing
        finally:
            await batcher.stop()

    timing = run(scenario)
    # it waited max_wait for company, then ran alone
    assert timing.queue_s == pytest.approx(0.05) and timing.batch_units == 1


def test_batcher_lone_caller_pays_max_wait_only_before_the_first_batch():
    """After one batch the batcher knows a single caller is active and stops waiting for more."""
    recorder, clock = Recorder(), FakeClock()

    async def scenario() -> list[BatchTiming]:
        batcher = await started(
            MicroBatcher(recorder, max_batch_size=8, max_wait_ms=50, clock=clock)
        )
        try:
            first = asyncio.create_task(batcher.submit(0))
            await settle()
            assert not first.done()  # nothing known yet: the first batch waits max_wait
            clock.now += 0.05
            timings = [(await asyncio.wait_for(first, timeout=LONG_WAIT_S / 20))[1]]
            # the clock stands still from here: a later caller that waited would never finish
            for i in (1, 2):
                submitted = batcher.submit(i)
                timings.append((await asyncio.wait_for(submitted, timeout=LONG_WAIT_S / 20))[1])
            return timings
        finally:
            await batcher.stop()

    timings = run(scenario)
    assert timings[0].queue_s == pytest.approx(0.05)
    assert [timing.queue_s for timing in timings[1:]] == [0.0, 0.0]
    assert recorder.batches == [[0], [1], [2]]


@pytest.mark.parametrize(("running", "queued"), [(4, 2), (2, 4)])
def test_batcher_merges_a_cohort_split_by_a_long_batch(running: int, queued: int):
    """Callers that queued behind a running batch wait for the ones in it to come back.

    ``running`` callers are in a batch that runs longer than max_wait while ``queued`` more
    queue behind it. The next batch then expects all of them (the most that were waiting at
    once) and gathers them, instead of leaving the callers split into two cohorts. 2 running
    and 4 queued is the split that shows it: expecting only the last batch's size (2) would run
    the 4 at once; 4 and 2 merge either way (the 2 are fewer than 4).
    """
    recorder, clock = Recorder(), FakeClock()
    everyone = running + queued

    async def scenario() -> None:
        batcher = await started(
            MicroBatcher(recorder, max_batch_size=16, max_wait_ms=50, clock=clock)
        )

        async def caller(name: str, rounds: int) -> None:
            for round_ in range(rounds):
                await batcher.submit(f"{name}{round_}")

        try:
            recorder.hold.clear()
            first = [asyncio.create_task(caller(f"a{i}-", 2)) for i in range(running)]
            await settle()
            clock.now += 0.05  # nothing known yet: the first batch waited max_wait
            await wait_entered(recorder)  # the first callers are in a batch, held there
            late = [asyncio.create_task(caller(f"b{i}-", 1)) for i in range(queued)]
            await settle()
            clock.now += 1.0  # the batch ran far longer than max_wait
            recorder.hold.set()
            # the clock stands still from here: the merged batch must not need max_wait
            await asyncio.wait_for(asyncio.gather(*first, *late), timeout=LONG_WAIT_S / 20)
        finally:
            await batcher.stop()

    run(scenario)
    assert [len(batch) for batch in recorder.batches] == [running, everyone]
    want = [f"a{i}-1" for i in range(running)] + [f"b{i}-0" for i in range(queued)]
    assert sorted(recorder.batches[1]) == want


# ---------------------------------------------------------------------------- policy


def queued(items: int, units: int, *, idle_since: float = 0.0) -> QueueState:
    """A queue whose oldest item arrived at 1000 s, in a batcher of 8 units."""
    return QueueState(items, units, 8, first_enqueued=1000.0, idle_since=idle_since)


def test_batcher_cohort_policy_waits_max_wait_until_a_batch_has_run():
    policy = CohortPolicy(max_wait_ms=50)
    assert policy.flush_at(queued(3, 3)) == pytest.approx(1000.05)  # no cohort known yet
    assert policy.flush_at(queued(2, 8)) == -math.inf  # full: start now


def test_batcher_cohort_policy_waits_only_for_the_expected_cohort():
    policy = CohortPolicy(max_wait_ms=50)
    policy.batch_done(3)  # three callers were in flight together
    assert policy.flush_at(queued(3, 3)) == -math.inf  # all three are here
    assert policy.flush_at(queued(2, 2)) == pytest.approx(1000.05)
    # queued behind a batch that finished later: max_wait counts from when it could start
    assert policy.flush_at(queued(2, 2, idle_since=1000.2)) == pytest.approx(1000.25)
    policy.batch_done(0)
    assert policy.flush_at(queued(1, 1)) == -math.inf  # a lone caller never waits


def test_batcher_follows_the_policy_it_is_given():
    """A policy of two lambdas holds the batch until three callers are queued (the default
    would start at once: max_wait_ms=0) and hears how many were in flight together."""
    recorder, clock = Recorder(), FakeClock()
    seen: list[QueueState] = []
    cohorts: list[int] = []
    policy = SimpleNamespace(
        flush_at=lambda queue: (
            seen.append(queue) or (-math.inf if queue.items >= 3 else clock.now + LONG_WAIT_S)
        ),
        batch_done=cohorts.append,
    )

    async def scenario() -> None:
        batcher = await started(
            MicroBatcher(recorder, max_batch_size=8, max_wait_ms=0, clock=clock, policy=policy)
        )
        try:
            first = [asyncio.create_task(batcher.submit(i)) for i in range(2)]
            await settle()
            assert recorder.batches == [] and not any(task.done() for task in first)
            last = batcher.submit(2)
            await asyncio.wait_for(asyncio.gather(*first, last), timeout=LONG_WAIT_S / 20)
        finally:
            await batcher.stop()

    run(scenario)
    assert recorder.batches == [[0, 1, 2]]
    assert cohorts == [3]
    assert seen[-1] == QueueState(3, 3, 8, first_enqueued=1000.0, idle_since=0.0)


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
    recorder, clock = Recorder(), FakeClock()
    recorder.hold.clear()

    async def scenario() -> None:
        batcher = await started(
            MicroBatcher(recorder, max_batch_size=1, max_wait_ms=0, clock=clock)
        )
        try:
            first = asyncio.create_task(batcher.submit("running"))
            await wait_entered(recorder)
            late = asyncio.create_task(batcher.submit("late", timeout_s=0.05))
            patient = asyncio.create_task(batcher.submit("patient", timeout_s=30))
            await asyncio.sleep(0)  # both queued
            clock.now += 0.1  # past the late one's deadline, far from the patient one's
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
    """Each batch plays 50 ms on the fake clock: the timings and counters add up exactly."""
    clock = FakeClock()
    observed: list[tuple[int, float]] = []

    def process(items: list[str]) -> list[str]:
        clock.now += 0.05  # the model's time, as the batcher's clock sees it
        return items

    async def scenario() -> list[BatchTiming]:
        batcher = await started(
            MicroBatcher(
                process,
                max_batch_size=3,
                max_wait_ms=0,
                size_of=len,
                on_batch=lambda units, seconds: observed.append((units, seconds)),
                clock=clock,
            )
        )
        try:
            outcomes = await asyncio.gather(*(batcher.submit("ab") for _ in range(3)))
            stats = batcher.stats
            assert (stats.batches, stats.items, stats.units) == (3, 3, 6)
            assert stats.busy_seconds == pytest.approx(0.15)
            assert stats.last_batch_units == 2
            return [timing for _, timing in outcomes]
        finally:
            await batcher.stop()

    timings = run(scenario)
    # one item per batch (2 + 2 units > 3): each waited for the batches before it
    assert [timing.queue_s for timing in timings] == pytest.approx([0.0, 0.05, 0.10])
    assert [timing.model_s for timing in timings] == pytest.approx([0.05] * 3)
    assert {timing.batch_units for timing in timings} == {2}
    assert [units for units, _ in observed] == [2, 2, 2]
    assert [seconds for _, seconds in observed] == pytest.approx([0.05] * 3)
