"""End-to-end fixtures: real ``reward-service serve`` processes and an in-process reference engine.

* ``reference_engine`` — the session's ``tiny_engine`` (tests/conftest.py): the same preset,
  seed and dtype as the servers (float32; servers get ``--dtype float32`` since the service's
  ``auto`` may pick bfloat16), warmed once; the oracle for every number a server returns. Its disk
  text cache is the servers' ``<cache_dir>/text`` (``e2e_cache_dir`` is ``tiny_cache_dir``), so
  their warm-up reads files instead of computing the vocabulary.
* ``server`` / ``server_url`` — one real server on a free 127.0.0.1 port for the session.
* ``server_factory`` — start more servers (a given port, or a Unix socket) and (re)start or stop
  them inside a test; everything it started is stopped at the end of the test.
* ``CountingTransport`` — the real ``httpx.HTTPTransport``, counting requests per path.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from reward_service.engine import RewardEngine
from tests.conftest import FRAMES_DIR, read_frame
from tests.servers import ServerProcess, free_port

READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 15.0


class CountingTransport(httpx.BaseTransport):
    """The real HTTP transport, counting every attempt per URL path (failed ones included)."""

    def __init__(self, inner: httpx.BaseTransport | None = None) -> None:
        self.inner = inner or httpx.HTTPTransport()
        self.paths: Counter[str] = Counter()

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        self.paths[request.url.path] += 1
        return self.inner.handle_request(request)

    def close(self) -> None:
        self.inner.close()


@pytest.fixture(scope="session")
def e2e_cache_dir(tiny_cache_dir: Path) -> Path:
    return tiny_cache_dir


@pytest.fixture(scope="session")
def reference_engine(tiny_engine: RewardEngine) -> RewardEngine:
    """The servers' twin in process: same preset (TINY), seed (synthetic:0) and dtype."""
    return tiny_engine


@pytest.fixture(scope="session")
def server(
    reference_engine: RewardEngine, e2e_cache_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ServerProcess]:
    """The session's server. Depends on ``reference_engine`` so the text cache is filled first."""
    log_path = tmp_path_factory.mktemp("e2e-server") / "server.log"
    process = ServerProcess(e2e_cache_dir, log_path=log_path)
    try:
        yield process.start()
    finally:
        process.stop()


@pytest.fixture(scope="session")
def server_url(server: ServerProcess) -> str:
    return server.url


ServerFactory = Callable[..., ServerProcess]


@pytest.fixture
def server_factory(
    reference_engine: RewardEngine, e2e_cache_dir: Path, tmp_path: Path
) -> Iterator[ServerFactory]:
    """``server_factory(port=...)`` / ``server_factory(uds=...)`` → a started, ready server.

    ``cache_dir=`` gives it another (e.g. empty, so its warm-up takes seconds) text cache;
    ``wait=False`` returns without waiting for ``/readyz``.
    """
    started: list[ServerProcess] = []

    def start(
        *,
        port: int | None = None,
        uds: Path | None = None,
        cache_dir: Path | None = None,
        wait: bool = True,
    ) -> ServerProcess:
        if port is None and uds is None:
            port = free_port()
        log_path = tmp_path / f"server-{len(started)}.log"
        process = ServerProcess(cache_dir or e2e_cache_dir, port, uds=uds, log_path=log_path)
        started.append(process)
        return process.start(wait=wait)

    try:
        yield start
    finally:
        for process in started:
            process.stop()


FRAME_NAMES = tuple(
    f"{scene}/{path.name}"
    for scene in ("pig_hunt", "cow_hunt")
    for path in sorted((FRAMES_DIR / scene).glob("*.png"))
)


@pytest.fixture(scope="session")
def replay_frames() -> tuple[np.ndarray, ...]:
    """Every real test frame (pig_hunt then cow_hunt), uint8 [160, 256, 3], read-only."""
    frames = []
    for name in FRAME_NAMES:
        frame = read_frame(name)
        frame.setflags(write=False)
        frames.append(frame)
    return tuple(frames)
