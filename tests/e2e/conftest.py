"""End-to-end fixtures: real ``reward-service serve`` processes and an in-process reference engine.

* ``reference_engine`` — ``RewardEngine.from_checkpoint("synthetic:0", config=TINY)``: the same
  preset, seed and dtype as the servers (float32; servers get ``--dtype float32`` since the
  service's ``auto`` may pick bfloat16), warmed once; the oracle for every number a server
  returns. Its disk text cache is the servers' ``<cache_dir>/text``, so their warm-up is ~66 file
  reads.
* ``server`` / ``server_url`` — one real server on a free 127.0.0.1 port for the session.
* ``server_factory`` — start more servers (a given port, or a Unix socket) and (re)start or stop
  them inside a test; everything it started is stopped at the end of the test.
* ``CountingTransport`` — the real ``httpx.HTTPTransport``, counting requests per path.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from reward_service.engine import RewardEngine
from reward_service.models.config import TINY
from tests.conftest import FRAMES_DIR, read_frame

REPO_ROOT = Path(__file__).resolve().parents[2]
READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 15.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class ServerProcess:
    """``reward-service serve`` (tiny synthetic twin) as a subprocess; restartable.

    Exactly one of ``port`` / ``uds``. Its stderr and stdout go to ``log_path`` (appended across
    restarts) and are quoted when it fails to become ready.
    """

    def __init__(
        self, cache_dir: Path, log_path: Path, *, port: int | None = None, uds: Path | None = None
    ) -> None:
        assert (port is None) != (uds is None), "give exactly one of port or uds"
        self.cache_dir, self.log_path, self.port, self.uds = cache_dir, log_path, port, uds
        self.process: subprocess.Popen[bytes] | None = None
        self.history: list[subprocess.Popen[bytes]] = []

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}" if self.port is not None else "http://localhost"

    def command(self) -> list[str]:
        bind = ["--port", str(self.port)] if self.port is not None else ["--uds", str(self.uds)]
        return [
            sys.executable,
            "-m",
            "reward_service.cli",
            "serve",
            "--checkpoint",
            "synthetic:0",
            "--model-preset",
            "tiny",
            "--cache-dir",
            str(self.cache_dir),
            "--dtype",
            "float32",  # the reference precision; "auto" may pick bfloat16 on AMX CPUs
            "--log-level",
            "warning",
            "--shutdown-grace-s",
            "5",
            *bind,
        ]

    def start(self, *, wait: bool = True) -> ServerProcess:
        """Start (or start again, on the same port/socket); by default wait for ``/readyz``
        (``wait=False``: return at once; ``wait_ready("/healthz")`` waits for the socket only)."""
        assert self.process is None or self.process.poll() is not None, "already running"
        with self.log_path.open("ab") as log:
            log.write(f"--- start {time.strftime('%X')}: {' '.join(self.command())}\n".encode())
            self.process = subprocess.Popen(
                self.command(), cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT
            )
        self.history.append(self.process)
        if wait:
            self.wait_ready()
        return self

    def log_tail(self, chars: int = 4000) -> str:
        return self.log_path.read_text(errors="replace")[-chars:]

    def http(self, timeout: float = 2.0) -> httpx.Client:
        transport = httpx.HTTPTransport(uds=str(self.uds)) if self.uds is not None else None
        return httpx.Client(base_url=self.url, timeout=timeout, transport=transport)

    def wait_ready(self, path: str = "/readyz", timeout_s: float = READY_TIMEOUT_S) -> None:
        """Poll ``path`` until 200; fail with the server's log if it exits or times out."""
        assert self.process is not None
        deadline = time.monotonic() + timeout_s
        last = "no answer"
        with self.http() as client:
            while time.monotonic() < deadline:
                if self.process.poll() is not None:
                    pytest.fail(
                        f"reward-service serve exited with {self.process.returncode}:\n"
                        + self.log_tail()
                    )
                if self.uds is not None and not _unix_socket_accepts(self.uds):
                    # (httpcore 1.0 leaks the socket of a failed AF_UNIX connect: don't try)
                    last = f"{self.uds} does not accept connections yet"
                    time.sleep(0.05)
                    continue
                try:
                    response = client.get(path)
                except httpx.TransportError as exc:
                    last = repr(exc)
                else:
                    if response.status_code == 200:
                        return
                    last = f"{response.status_code} {response.text[:200]}"
                time.sleep(0.05)
        pytest.fail(f"{path} not 200 after {timeout_s} s ({last}):\n{self.log_tail()}")

    def stop(self) -> int | None:
        """SIGTERM (graceful drain), then wait; SIGKILL only if it hangs. Returns the exit code."""
        process = self.process
        if process is None:
            return None
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=STOP_TIMEOUT_S)
        return process.returncode


def _unix_socket_accepts(path: Path) -> bool:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        try:
            sock.connect(str(path))
        except OSError:
            return False
    return True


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
def e2e_cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("e2e-cache")


@pytest.fixture(scope="session")
def reference_engine(e2e_cache_dir: Path) -> RewardEngine:
    """The servers' twin in process: same preset (TINY), seed (synthetic:0) and dtype."""
    engine = RewardEngine.from_checkpoint(
        "synthetic:0", config=TINY, dtype="float32", cache_dir=e2e_cache_dir / "text"
    )
    engine.warm_up()
    return engine


@pytest.fixture(scope="session")
def server(
    reference_engine: RewardEngine, e2e_cache_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ServerProcess]:
    """The session's server. Depends on ``reference_engine`` so the text cache is filled first."""
    log_path = tmp_path_factory.mktemp("e2e-server") / "server.log"
    process = ServerProcess(e2e_cache_dir, log_path, port=free_port())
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
        process = ServerProcess(cache_dir or e2e_cache_dir, log_path, port=port, uds=uds)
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
