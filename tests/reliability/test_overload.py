"""Overload: a real server with a small queue, driven at about twice what it can compute.

The bounded queue must shed load instead of growing: every answer is 200 or a 503 ``overloaded``
with ``Retry-After`` that comes back sooner than a served request (it never waits for the model),
memory stays flat, and once the load stops the queue is empty and requests are served again. A
request whose queue deadline passes is answered 503 and never computed. Latencies are printed
(``-s``) for the README, never compared with a wall-clock threshold: 2 shared cores are noisy.
"""

from __future__ import annotations

import statistics
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.conftest import copy_warm_cache
from tests.reliability.helpers import MSGPACK_HEADERS, metric, rss_mb, small_frames_body
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

FRAMES_PER_REQUEST = 32
LOAD_SECONDS = 10.0
WORKERS = 12


@dataclass
class Outcome:
    status: int
    seconds: float
    code: str | None = None
    retry_after: str | None = None
    message: str = ""


def post(client: httpx.Client, body: bytes) -> Outcome:
    started = time.perf_counter()
    response = client.post("/v1/rewards", content=body, headers=MSGPACK_HEADERS)
    seconds = time.perf_counter() - started
    if response.status_code == 200:
        return Outcome(200, seconds)
    code, message = None, ""
    if response.headers.get("content-type", "").startswith("application/json"):
        error = response.json()["error"]
        code, message = error["code"], error["message"]
    return Outcome(
        response.status_code, seconds, code, response.headers.get("retry-after"), message
    )


def baseline_seconds(url: str, body: bytes, count: int = 8) -> float:
    with httpx.Client(base_url=url, timeout=30) as client:
        post(client, body)  # warm the connection and the kernels
        outcomes = [post(client, body) for _ in range(count)]
    assert all(o.status == 200 for o in outcomes), outcomes
    return statistics.median(o.seconds for o in outcomes)


def p95(values: list[float]) -> float:
    return float(np.percentile(values, 95)) if values else 0.0


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path) -> Path:
    """The module's servers warm up from a copy of the warm tiny text cache."""
    return copy_warm_cache(tiny_warm_text, tmp_path_factory.mktemp("overload"))


def test_overload_sheds_load_with_prompt_503s_and_recovers(cache_dir: Path):
    args = (
        "--batching-max-queue-frames", "64",
        "--limits-max-frames-per-request", "64",
        "--batching-max-batch-frames", "32",
    )  # fmt: skip
    body = small_frames_body(FRAMES_PER_REQUEST)
    with ServerProcess(cache_dir, args=args) as server:
        assert server.process is not None
        pid = server.process.pid
        unloaded = baseline_seconds(server.url, body)
        capacity = FRAMES_PER_REQUEST / unloaded  # frames/s, one request at a time
        rate = 2 * capacity / FRAMES_PER_REQUEST  # requests/s offered: 2× capacity, open loop

        local = threading.local()
        clients: list[httpx.Client] = []
        lock = threading.Lock()

        def client() -> httpx.Client:
            if not hasattr(local, "client"):
                local.client = httpx.Client(base_url=server.url, timeout=30)
                with lock:
                    clients.append(local.client)
            return local.client

        idle_rss = rss_mb(pid)
        rss: list[tuple[float, float]] = []  # (seconds into the load, MB)
        stop = threading.Event()

        queued: list[float] = []  # the server's own queue gauge, frames

        def sample() -> None:
            with httpx.Client(base_url=server.url, timeout=10) as scraper:
                for tick in range(10_000):
                    if stop.wait(0.1):
                        return
                    rss.append((time.monotonic() - started, rss_mb(pid)))
                    if tick % 3 == 0:
                        queued.append(metric(scraper.get("/metrics").text, "reward_queue_frames"))

        started = time.monotonic()
        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        futures = []
        with ThreadPoolExecutor(WORKERS) as pool:
            index = 0
            while (now := time.monotonic()) - started < LOAD_SECONDS and index < 10_000:
                due = started + index / rate
                if due > now:
                    time.sleep(due - now)
                futures.append(pool.submit(lambda: post(client(), body)))
                index += 1
            outcomes = [f.result(timeout=60) for f in futures]
        elapsed = time.monotonic() - started
        stop.set()
        sampler.join(5)
        for c in clients:
            c.close()

        time.sleep(0.5)  # let the server settle
        recovered = baseline_seconds(server.url, body, count=5)  # all 200 again
        metrics = httpx.get(server.url + "/metrics", timeout=10).text

    ok = [o for o in outcomes if o.status == 200]
    shed = [o for o in outcomes if o.status == 503]
    share = len(shed) / len(outcomes)
    # One batch in the model already costs ~100 MB of transient working set (sampled between
    # sequential requests it is invisible), and the allocator's per-thread arenas make the peak
    # wander by ~100 MB more. Bounded means: the peak stays within a fixed margin of idle, and the
    # second half of the load peaks no higher than the first half (+ margin), i.e. no growth.
    at_start = max(mb for t, mb in rss if t <= 1.0)
    peak = max(mb for _, mb in rss)
    growth = peak - at_start
    first_half = max(mb for t, mb in rss if t <= LOAD_SECONDS / 2)
    second_half = max(mb for t, mb in rss if t > LOAD_SECONDS / 2)
    print(
        f"\noverload: {len(outcomes)} requests in {elapsed:.1f} s at {rate:.1f}/s offered "
        f"(2x {capacity:.0f} frames/s); 200: {len(ok)}, 503: {len(shed)} ({share:.0%}); "
        f"503 latency p50 {statistics.median([o.seconds for o in shed]) * 1000:.0f} ms "
        f"p95 {p95([o.seconds for o in shed]) * 1000:.0f} ms; 200 latency p95 "
        f"{p95([o.seconds for o in ok]) * 1000:.0f} ms; RSS idle {idle_rss:.0f}, load start "
        f"{at_start:.0f}, peak {peak:.0f} MB (+{growth:.1f} during the load; halves peak at "
        f"{first_half:.0f} / {second_half:.0f}); queue max {max(queued):.0f} frames; "
        f"latency unloaded {unloaded * 1000:.0f} ms, after the load {recovered * 1000:.0f} ms"
    )
    assert {o.status for o in outcomes} <= {200, 503}, {o.status for o in outcomes}
    assert ok and shed, "the load should be both served and shed"
    assert all(o.code == "overloaded" and o.retry_after for o in shed), shed[:3]
    assert all(int(o.retry_after or 0) >= 1 for o in shed)
    # shedding is prompt: a 503 skips the queue and the model, so it beats a served request
    assert statistics.median(o.seconds for o in shed) < statistics.median(o.seconds for o in ok)
    assert 0 < max(queued) <= 64, queued  # it filled, and never beyond its bound
    assert peak - idle_rss < 400, (idle_rss, rss)  # a generous cap over idle
    assert second_half - first_half < 100, rss  # and no growth while the load goes on
    assert metric(metrics, "reward_queue_frames") == 0  # nothing left behind once it stops
    # the server counted what it answered: every 200 computed its frames, no 5xx but 503
    assert metric(metrics, "reward_frames_total") >= FRAMES_PER_REQUEST * len(ok)
    assert metric(metrics, "reward_http_requests_total", route="/v1/rewards", status="503") == len(
        shed
    )


def test_overload_requests_past_their_deadline_are_refused_and_never_computed(cache_dir: Path):
    args = (
        "--batching-request-timeout-s", "0.2",
        "--batching-max-queue-frames", "1024",
        "--limits-max-frames-per-request", "64",
        "--batching-max-batch-frames", "32",
    )  # fmt: skip
    body = small_frames_body(64, seed=1)  # larger than a batch: each request is one model call
    with ServerProcess(cache_dir, args=args) as server:
        with httpx.Client(base_url=server.url, timeout=30) as client:
            assert post(client, body).status == 200
            before = metric(client.get("/metrics").text, "reward_frames_total")
        outcomes: list[Outcome] = []
        for burst in range(3):  # bounded: 3 bursts of 12 concurrent requests

            def one(_: int) -> Outcome:
                with httpx.Client(base_url=server.url, timeout=30) as c:
                    return post(c, body)

            with ThreadPoolExecutor(12) as pool:
                outcomes += list(pool.map(one, range(12)))
            if burst and any(o.status == 503 for o in outcomes):
                break
        with httpx.Client(base_url=server.url, timeout=30) as client:
            scraped = client.get("/metrics").text
            after = metric(scraped, "reward_frames_total")
            expired_count = metric(scraped, "reward_batcher_events_total", event="expired")
            assert post(client, small_frames_body(1)).status == 200  # still serving
        log = server.log()

    ok = [o for o in outcomes if o.status == 200]
    expired = [o for o in outcomes if o.status == 503]
    print(
        f"\ndeadline 0.2 s: {len(outcomes)} requests of 64 frames; 200: {len(ok)}, "
        f"503 expired: {len(expired)}; frames computed {after - before:.0f} "
        f"(= 64 x {len(ok)} answered)"
    )
    assert {o.status for o in outcomes} <= {200, 503}
    assert ok and expired
    for outcome in expired:
        assert outcome.code == "overloaded" and outcome.retry_after, outcome
        assert "deadline" in outcome.message, outcome
    # the expired requests were never handed to the model: only answered frames were computed
    assert after - before == 64 * len(ok)
    assert expired_count == len(expired)
    assert "Traceback" not in log
