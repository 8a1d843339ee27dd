"""SIGTERM drains: queued work finishes, new connections are refused, the process exits 0.

The real-process test sends SIGTERM to ``reward-service serve`` while several slow requests are
queued. Readiness turning false is only observable over HTTP in a window of at most one uvicorn
tick (0.1 s): right after that uvicorn closes the listening socket and every idle keep-alive
connection. The real-process test records what a keep-alive poller sees in that window but
cannot require the 503 (it may legitimately find its connection closed first); the in-process
test asserts it deterministically through the same ``DrainingServer.handle_exit`` hook.
"""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
import uvicorn

from reward_service.app import create_app
from reward_service.backends.mineclip import from_checkpoint
from reward_service.cli import draining_server_class, sigterm_drains
from reward_service.config import Settings
from reward_service.engine import RewardEngine
from reward_service.models.config import TINY
from tests.conftest import copy_warm_text
from tests.reliability.helpers import MSGPACK_HEADERS, metric, small_frames_body
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

GRACE_S = 20.0


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def test_drain_sigterm_finishes_queued_requests_refuses_new_ones_and_exits_0(
    warm_cache_dir: Path,
):
    requests, frames = 5, 256  # each 256-frame request is one model call of ~0.5 s on tiny
    args = (
        "--shutdown-grace-s", str(GRACE_S),
        "--batching-max-queue-frames", "2048",
        "--log-level", "info",
    )  # fmt: skip
    server = ServerProcess(warm_cache_dir, args=args).start()
    process = server.process
    assert process is not None
    body = small_frames_body(frames)
    try:
        with httpx.Client(base_url=server.url, timeout=30) as warm:
            first = warm.post("/v1/rewards", content=small_frames_body(1), headers=MSGPACK_HEADERS)
            assert first.status_code == 200, first.text
            computed_before = metric(warm.get("/metrics").text, "reward_frames_total")

        def slow(_: int) -> tuple[int, float]:
            with httpx.Client(base_url=server.url, timeout=60) as client:
                response = client.post("/v1/rewards", content=body, headers=MSGPACK_HEADERS)
                return response.status_code, time.monotonic()

        polls: list[tuple[float, str]] = []  # (seconds after SIGTERM, status or error)
        stop_polling = threading.Event()
        sigterm_at = [float("inf")]

        def poll_readiness() -> None:
            with httpx.Client(base_url=server.url, timeout=5) as keep_alive:
                deadline = time.monotonic() + 30
                while not stop_polling.is_set() and time.monotonic() < deadline:
                    try:
                        response = keep_alive.get("/readyz")
                        outcome = str(response.status_code)
                        if response.status_code == 503:
                            outcome += " " + response.json()["error"]["code"]
                    except httpx.TransportError as exc:
                        outcome = type(exc).__name__
                    polls.append((time.monotonic() - sigterm_at[0], outcome))
                    if outcome[0].isalpha() and time.monotonic() > sigterm_at[0] + 1:
                        return  # the server closed the connection and stopped listening
                    time.sleep(0.002)

        poller = threading.Thread(target=poll_readiness, daemon=True)
        poller.start()
        with ThreadPoolExecutor(requests) as pool:
            futures = [pool.submit(slow, i) for i in range(requests)]
            with httpx.Client(base_url=server.url, timeout=5) as probe:

                def all_admitted() -> bool:
                    """Every request is done or in the batcher: each is one model call, so with
                    frames still queued exactly one more is computing."""
                    text = probe.get("/metrics").text
                    done = metric(text, "reward_frames_total") - computed_before
                    queued = metric(text, "reward_queue_frames")
                    return queued > 0 and done + queued >= (requests - 1) * frames

                wait_for(all_admitted, 20, "the requests to be admitted")
            sigterm_at[0] = time.monotonic()
            process.send_signal(signal.SIGTERM)
            wait_for(lambda: "Shutting down" in server.log(), 5, "uvicorn to start shutting down")
            time.sleep(0.3)  # past uvicorn's closing of the listening socket
            pending_when_refused = sum(not f.done() for f in futures)
            with pytest.raises(httpx.ConnectError):
                httpx.get(server.url + "/healthz", timeout=2)
            results = [f.result(timeout=GRACE_S) for f in futures]
        exit_code = process.wait(GRACE_S)
        exited_at = time.monotonic()
    finally:
        stop_polling.set()
        server.stop()
    poller.join(5)
    log = server.log()

    drain_s = exited_at - sigterm_at[0]
    after = [outcome for t, outcome in polls if t >= 0]
    print(
        f"\ndrain: {requests} queued requests of {frames} frames, all "
        f"{sorted({s for s, _ in results})}; the last finished "
        f"{max(t for _, t in results) - sigterm_at[0]:.2f} s after SIGTERM; exit {exit_code} "
        f"{drain_s:.2f} s after SIGTERM (grace {GRACE_S:.0f} s); new connection refused with "
        f"{pending_when_refused} requests still running; readiness polls after SIGTERM: "
        f"{sorted(set(after))}"
    )
    assert [status for status, _ in results] == [200] * requests
    assert pending_when_refused >= 1, "the refusal should happen while the drain is running"
    assert exit_code == 0, log[-3000:]
    assert drain_s < GRACE_S
    assert "draining (readiness false, in-flight work finishes)" in log
    assert "shutting down: draining in-flight requests" in log
    assert "Traceback" not in log and "Cancel" not in log, log[-3000:]
    # readiness never comes back once it has gone: 200 … then 503 not_ready and/or closed
    first_not_ok = next((i for i, (_, o) in enumerate(polls) if o != "200"), len(polls))
    assert all(o != "200" for _, o in polls[first_not_ok:]), polls[first_not_ok:][:20]
    assert set(after) <= {"200", "503 not_ready", "RemoteProtocolError", "ConnectError",
                          "ReadError", "WriteError"}, set(after)  # fmt: skip


@pytest.fixture(scope="module")
def engine(tmp_path_factory: pytest.TempPathFactory, tiny_warm_text: Path) -> RewardEngine:
    cache = copy_warm_text(tiny_warm_text, tmp_path_factory.mktemp("drain-cache"))
    engine = from_checkpoint("synthetic:0", config=TINY, cache_dir=cache)
    engine.warm_up()
    return engine


def test_drain_handle_exit_turns_readiness_false_while_queued_work_finishes(engine, tmp_path):
    """In process, deterministic: the real ``DrainingServer.handle_exit`` (what SIGTERM calls)
    flips readiness to 503 ``not_ready`` at once and refuses new scoring requests, while the
    requests already queued complete with 200."""
    settings = Settings(
        checkpoint="synthetic:0",
        model_preset="tiny",
        dtype="float32",
        cache_dir=tmp_path,
        batching={"max_queue_frames": 1024},  # room for all three, even before one starts
    )
    app = create_app(settings, engine=engine)
    server = draining_server_class()(uvicorn.Config(app))
    body = small_frames_body(256)  # ~0.5 s of model time each

    async def main():
        async with app.router.lifespan_context(app):
            service = app.state.service
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
                assert (await client.get("/readyz")).status_code == 200

                def score():
                    return client.post("/v1/rewards", content=body, headers=MSGPACK_HEADERS)

                in_flight = [asyncio.create_task(score()) for _ in range(3)]
                batcher = service.batcher

                def all_admitted() -> bool:  # all three in the batcher, one still queued
                    return batcher.stats.items + batcher.in_flight >= 3 and batcher.queued_units > 0

                deadline = time.monotonic() + 10
                while not all_admitted() and time.monotonic() < deadline:
                    await asyncio.sleep(0.002)
                assert all_admitted()
                server.handle_exit(signal.SIGTERM, None)
                ready = await client.get("/readyz")
                late = await score()
                done = await asyncio.gather(*in_flight)
                health = await client.get("/healthz")
                return service, ready, late, done, health

    service, ready, late, done, health = asyncio.run(main())
    assert server.should_exit
    assert service.draining and not service.ready
    assert ready.status_code == 503 and ready.json()["error"]["code"] == "not_ready"
    assert ready.headers["retry-after"] == "1"
    assert late.status_code == 503 and late.json()["error"]["code"] == "not_ready"
    assert [r.status_code for r in done] == [200, 200, 200]
    assert health.status_code == 200  # alive while draining: not restarted by a liveness probe


def test_drain_sigterm_reaches_the_server_and_the_previous_handler_comes_back(tmp_path):
    """``serve`` runs uvicorn inside ``sigterm_drains``: a SIGTERM — one that arrives before
    uvicorn installs its handlers, and the one uvicorn re-raises after its graceful shutdown —
    goes to the server's ``handle_exit`` (stop, exit 0) instead of Python's default handler,
    which would end the process with -15; the handler found before is restored afterwards."""
    settings = Settings(checkpoint="synthetic:0", model_preset="tiny", cache_dir=tmp_path)
    server = draining_server_class()(uvicorn.Config(create_app(settings)))
    before = signal.getsignal(signal.SIGTERM)
    with sigterm_drains(server):
        assert not server.should_exit
        signal.raise_signal(signal.SIGTERM)
        assert server.should_exit
    assert signal.getsignal(signal.SIGTERM) is before
