"""A hanging LLM resolver must not take other requests' threads (issue 13, item 5).

The "LLM" here is a real loopback HTTP server that accepts the chat-completion request and then
trickles its answer a byte at a time for ever, so httpx's per-read timeout never fires: only the
resolver's own deadline ends a call (the half-open test shows it), or the test hanging up the
calls it holds (:meth:`TricklingLLM.release`). Against it: while the calls hang, instructions
that find every call slot busy are answered by the rules and image decoding beside them is
answered too, and once the circuit opens the LLM is not called at all. These are relations
between events (what finished while the LLM calls were still held), not timings, so they hold
on a machine of any speed or load; latencies are printed for the README only.
"""

from __future__ import annotations

import base64
import contextlib
import socket
import statistics
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from reward_service.targets import LLMResolver, TargetResolver
from tests.conftest import copy_warm_cache
from tests.servers import ServerProcess

pytestmark = pytest.mark.slow

LLM_TIMEOUT_S = 120.0  # far beyond the test: the hanging calls end when the test releases them
LLM_SLOTS = 2
CIRCUIT_FAILURES = LLM_SLOTS  # the first wave of hanging calls opens the circuit
INSTRUCTIONS = [
    f"obtain {n} {item} in the {place}"
    for n, (item, place) in enumerate(
        [("beef", "plains"), ("wool", "forest"), ("porkchop", "swamp"), ("log", "jungle")] * 3,
        start=2,
    )
]
HANG_GUARD_S = 60.0
EXPECTED = {"beef": "cow", "wool": "sheep", "porkchop": "pig", "log": "tree"}


class TricklingLLM:
    """Accepts chat requests and answers one header byte every 0.2 s, never finishing, until
    :meth:`release` hangs up the connections held so far (later ones trickle again)."""

    def __init__(self) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.connections = 0
        self.stop = threading.Event()
        self._open: list[socket.socket] = []
        self._threads = [threading.Thread(target=self._accept, daemon=True)]
        self._threads[0].start()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    def _accept(self) -> None:
        self.listener.settimeout(0.1)
        while not self.stop.is_set():
            try:
                conn, _ = self.listener.accept()
            except TimeoutError:
                continue
            self.connections += 1
            self._open.append(conn)
            thread = threading.Thread(target=self._trickle, args=(conn,), daemon=True)
            thread.start()
            self._threads.append(thread)

    def _trickle(self, conn: socket.socket) -> None:
        with contextlib.suppress(OSError):
            conn.settimeout(1.0)
            conn.recv(65536)  # the request (small enough for one read)
            conn.sendall(b"HTTP/1.1 200 OK\r\nX-Slow: ")
            while not self.stop.wait(0.2):
                conn.sendall(b"z")

    def release(self) -> None:
        """Hang up every connection accepted so far: those LLM calls fail at once."""
        for conn in self._open:
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        self.stop.set()
        for thread in self._threads:
            thread.join(5)
        for conn in self._open:
            conn.close()
        self.listener.close()


@pytest.fixture(scope="module")
def llm() -> Iterator[TricklingLLM]:
    server = TricklingLLM()
    yield server
    server.close()


@pytest.fixture(scope="module")
def server(
    tmp_path_factory: pytest.TempPathFactory, llm: TricklingLLM, tiny_warm_text: Path
) -> Iterator[ServerProcess]:
    cache = copy_warm_cache(tiny_warm_text, tmp_path_factory.mktemp("hostile-llm"))
    args = (
        "--llm-base-url", llm.base_url,
        "--llm-timeout-s", str(LLM_TIMEOUT_S),
        "--llm-max-concurrent-calls", str(LLM_SLOTS),
        "--llm-circuit-failures", str(CIRCUIT_FAILURES),
        "--llm-circuit-open-s", "600",
    )  # fmt: skip
    with ServerProcess(cache, args=args) as process:
        yield process


def png_body() -> dict:
    frame = np.random.default_rng(0).integers(0, 256, (160, 256, 3), dtype=np.uint8)
    ok, png = cv2.imencode(".png", frame)
    assert ok
    return {"frames": [{"png": base64.b64encode(png.tobytes()).decode()}], "target": "cow"}


def test_hostile_llm_hangs_cost_other_requests_nothing(
    server: ServerProcess, llm: TricklingLLM
) -> None:
    body = png_body()
    normal = server.http(timeout=60)  # one kept-alive client for the requests beside the attack

    def decode_request() -> float:
        started = time.perf_counter()
        response = normal.post("/v1/rewards", json=body)
        assert response.status_code == 200, response.text
        return time.perf_counter() - started

    def resolve(instruction: str, client: httpx.Client | None = None) -> tuple[float, dict]:
        with contextlib.ExitStack() as stack:
            client = client or stack.enter_context(server.http(timeout=60))
            started = time.perf_counter()
            response = client.post("/v1/targets", json={"instruction": instruction})
            assert response.status_code == 200, response.text
            return time.perf_counter() - started, response.json()

    def wait_for(condition, what: str) -> None:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + HANG_GUARD_S  # a hang guard, not a measurement
        while not condition():
            assert time.monotonic() < deadline, f"not {what} after {HANG_GUARD_S} s"
            time.sleep(0.01)

    with normal, contextlib.ExitStack() as stack:
        before = statistics.median(decode_request() for _ in range(5))
        # clients made up front: making one is CPU work that would slow the requests beside
        attackers = [stack.enter_context(server.http(timeout=60)) for _ in INSTRUCTIONS]
        start = llm.connections
        with ThreadPoolExecutor(len(INSTRUCTIONS)) as pool:
            attack = [
                pool.submit(resolve, t, c) for t, c in zip(INSTRUCTIONS, attackers, strict=True)
            ]
            wait_for(lambda: llm.connections - start == LLM_SLOTS, "every call slot in use")
            # the instructions that found every slot busy are answered without waiting for a
            # slot: all but the LLM_SLOTS hanging ones finish while those still hang
            others = len(INSTRUCTIONS) - LLM_SLOTS
            wait_for(lambda: sum(f.done() for f in attack) == others, "the others answered")
            beside = [decode_request() for _ in range(5)]
            # decoding never waited for the LLM: answered while its calls still hang
            hanging = [f for f in attack if not f.done()]
            assert len(hanging) == LLM_SLOTS
            llm.release()  # the held calls fail: rules, and the circuit opens
            resolved = [future.result() for future in attack]
        calls_during_attack = llm.connections - start
        # the circuit is open: new instructions go straight to the rules, the LLM sees nothing
        after = [resolve(f"hunt a cow number {n}", normal) for n in range(5)]
    assert llm.connections - start == calls_during_attack

    for (_, answer), text in zip(resolved, INSTRUCTIONS, strict=True):
        assert answer["source"] == "rules"
        assert answer["target"] == EXPECTED[text.split()[2]]
    expected_after = {
        "target": "cow", "object_centric": True, "source": "rules", "resolver": "rules-minecraft"
    }  # fmt: skip
    assert all(answer == expected_after for _, answer in after), after
    # one call per slot; the other instructions found every slot busy and used the rules
    assert calls_during_attack == LLM_SLOTS
    slowest_other = max(
        seconds
        for future, (seconds, _) in zip(attack, resolved, strict=True)
        if future not in hanging
    )
    print(
        f"\nhanging LLM ({len(INSTRUCTIONS)} concurrent instructions, {LLM_SLOTS} call slots): "
        f"{calls_during_attack} LLM calls, the others answered by the rules in at most "
        f"{slowest_other:.2f} s while those hung; PNG request median {before * 1000:.0f} ms "
        f"before, {statistics.median(beside) * 1000:.0f} ms beside (max "
        f"{max(beside) * 1000:.0f} ms); circuit open: {max(s for s, _ in after) * 1000:.0f} ms "
        "per instruction, 0 LLM calls"
    )


def test_hostile_llm_circuit_half_opens_and_closes(llm: TricklingLLM, tmp_path: Path) -> None:
    """After ``circuit_open_s`` one call is tried again; a failure reopens at once."""
    resolver = LLMResolver(
        llm.base_url, "m", None, timeout_s=0.3, circuit_failures=2, circuit_open_s=0.5
    )
    try:
        rules = TargetResolver(llm=resolver)
        start = llm.connections
        for _ in range(2):
            assert rules.resolve("obtain beef").source == "rules"
        assert llm.connections - start == 2 and not resolver.breaker.allows()
        assert rules.resolve("obtain wool").target == "sheep"  # open: no call
        assert llm.connections - start == 2
        time.sleep(0.6)
        assert resolver.breaker.allows()
        rules.resolve("obtain porkchop")  # half open: one call, which fails
        deadline = time.monotonic() + 5
        while llm.connections - start < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert llm.connections - start == 3 and not resolver.breaker.allows()
    finally:
        resolver.close()
