"""Fast unit checks of three guards that only the reliability suites (real servers) exercised
(issue 29): the LLM circuit's half-open state, the body budget given back after each request,
and which caller request ids are echoed. Each drives the real component directly: the ASGI
middlewares over a tiny ASGI app, the circuit by its outcomes."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from reward_service.api.guard import BodyBudget, RequestGuard
from reward_service.api.metrics import Metrics
from reward_service.api.observe import RequestObserver
from reward_service.targets.llm import CircuitBreaker


async def echo_app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    """A route that reads its whole body and answers 200 with it."""
    body = b""
    while True:
        message = await receive()
        body += message.get("body", b"")
        if not message.get("more_body", False):
            break
    await send({"type": "http.response.start", "status": 200, "headers": []})
    await send({"type": "http.response.body", "body": body})


def call(app: Any, body: bytes = b"", headers: tuple[tuple[bytes, bytes], ...] = ()) -> list[dict]:
    """One POST through ``app``; the messages it sent."""
    scope = {
        "type": "http",
        "method": "POST",
        "path": "/v1/rewards",
        "raw_path": b"/v1/rewards",
        "query_string": b"",
        "headers": [(b"content-type", b"application/json"), *headers],
    }
    sent: list[dict] = []
    messages = [{"type": "http.request", "body": body, "more_body": False}]

    async def receive() -> dict:
        return messages.pop(0) if messages else {"type": "http.disconnect"}

    async def send(message: dict) -> None:
        sent.append(message)

    asyncio.run(app(scope, receive, send))
    return sent


def status(sent: list[dict]) -> int:
    return next(m["status"] for m in sent if m["type"] == "http.response.start")


# --------------------------------------------------------------------------- LLM circuit


def test_llm_circuit_opens_after_a_streak_and_stays_open():
    breaker = CircuitBreaker(failures=3, open_s=600.0)
    assert [breaker.record(False) for _ in range(3)] == [False, False, True]
    assert not breaker.allows()  # open: no call for open_s


def test_llm_circuit_half_opens_one_failure_reopens_a_success_closes():
    breaker = CircuitBreaker(failures=3, open_s=0.0)  # open_s over at once: half open
    assert [breaker.record(False) for _ in range(3)] == [False, False, True]
    assert breaker.allows()
    assert breaker.record(False) is True  # half open: one failure reopens, not a new streak
    assert breaker.record(True) is False  # a success closes it
    assert [breaker.record(False) for _ in range(3)] == [False, False, True]  # a full streak


# --------------------------------------------------------------------------- body budget


def test_guard_gives_the_body_budget_back_after_each_request():
    """Two 100-byte bodies in a row against a 150-byte budget: each fits once the one before
    gave its bytes back (held would otherwise grow until every request is 503)."""
    budget = BodyBudget(150)
    guard = RequestGuard(echo_app, max_body_bytes=100, budget=budget)
    for _ in range(3):
        sent = call(guard, b"x" * 100)
        assert status(sent) == 200 and sent[-1]["body"] == b"x" * 100
        assert budget.held == 0


def test_guard_refuses_a_body_over_the_budget_and_gives_back_what_it_held():
    budget = BodyBudget(150)
    budget.take(100)  # another request in flight holds 100 bytes
    guard = RequestGuard(echo_app, max_body_bytes=100, budget=budget)
    assert status(call(guard, b"x" * 60)) == 503
    assert budget.held == 100  # only the other request's bytes
    budget.give_back(100)
    assert status(call(guard, b"x" * 60)) == 200 and budget.held == 0


# --------------------------------------------------------------------------- request ids


def echoed_id(caller_id: bytes) -> str:
    sent = call(
        RequestObserver(echo_app, metrics=Metrics()), headers=((b"x-request-id", caller_id),)
    )
    start = next(m for m in sent if m["type"] == "http.response.start")
    return dict(start["headers"])[b"x-request-id"].decode("latin-1")


@pytest.mark.parametrize("caller_id", [b"bug-1", b"A.b_c-9", b"x" * 64])
def test_observer_echoes_a_plain_caller_request_id(caller_id: bytes):
    assert echoed_id(caller_id) == caller_id.decode()


@pytest.mark.parametrize(
    "caller_id",
    [b'a"b', b"a b", b"<script>", b"a;b=c", b"x" * 65, "caf\u00e9".encode("latin-1"), b"a\tb"],
    ids=["quote", "space", "markup", "semicolon", "overlong", "latin-1", "tab"],
)
def test_observer_replaces_any_other_caller_request_id(caller_id: bytes):
    """Ids are echoed in headers and bodies and written to logs: only a plain token is kept,
    not merely anything without CR/LF."""
    echoed = echoed_id(caller_id)
    assert echoed != caller_id.decode("latin-1")
    assert len(echoed) == 32 and all(c in "0123456789abcdef" for c in echoed)  # a fresh uuid4


# --------------------------------------------------------------------------- 499 or 500


class ProxyFetchCancelled(Exception):
    """What Ray Serve's replica-side ``receive`` raises when its proxy's fetch of the body is
    cancelled because the client left mid-upload (``ray.exceptions.TaskCancelledError``)."""


def recorded_statuses(app: Any, receive: Any) -> list[str]:
    """The status labels ``RequestObserver`` counted for one request through ``app``."""
    metrics = Metrics()
    scope = {"type": "http", "method": "POST", "path": "/v1/rewards", "headers": []}

    async def send(message: dict) -> None:
        pass

    with pytest.raises(Exception):  # noqa: B017 (the failure propagates, whichever it is)
        asyncio.run(RequestObserver(app, metrics=metrics)(scope, receive, send))
    return [
        sample.labels["status"]
        for family in metrics.requests.collect()
        for sample in family.samples
        if sample.name.endswith("_total") and sample.value == 1
    ]


async def reading_app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    await receive()
    raise AssertionError("unreachable: receive raised")


async def failing_app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    raise RuntimeError("the service failed")


def test_observer_counts_a_body_that_broke_off_in_receive_as_499():
    """Ray Serve's proxy raises from ``receive`` when the client leaves mid-upload: the
    client's doing (499), not the service failing (500), as with uvicorn's disconnect."""

    async def broken_receive() -> dict:
        raise ProxyFetchCancelled()

    assert recorded_statuses(reading_app, broken_receive) == ["499"]


def test_observer_counts_an_app_failure_before_any_answer_as_500():
    async def receive() -> dict:
        return {"type": "http.request", "body": b"{}", "more_body": False}

    assert recorded_statuses(failing_app, receive) == ["500"]
