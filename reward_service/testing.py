"""``reward-service serve`` as a real subprocess on 127.0.0.1, started and awaited until ready.

For integration tests and benchmarks (ours and users'): the way aiohttp ships ``test_utils``, so a
trainer's own test suite can run the real server on the tiny synthetic model without copying this
start / wait-for-``/readyz`` / drain logic. Standard library and httpx only: no torch is loaded in
the calling process.

Example::

    from reward_service.testing import ServerProcess

    with ServerProcess(Path("/tmp/reward-cache")) as server:
        httpx.get(server.url + "/v1/model").json()["synthetic"]  # True
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

__all__ = ["ServerProcess", "free_port", "unix_socket_accepts"]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class ServerProcess:
    """``reward-service serve`` in a subprocess (tiny synthetic model, float32 by default).

    Restartable on the same port or socket; output goes to ``log_path`` (appended across
    restarts) and is quoted when it fails to become ready.

    Args:
        cache_dir: text-feature cache directory (share one to skip the warm-up cost).
        port: TCP port (default: a free one, unless ``uds`` is given).
        args: extra CLI flags.
        uds: listen on this Unix socket instead of TCP.
        log_path: where the output goes (default: in ``cache_dir``).
        preset, dtype: model preset and precision ("float32" is the reference; the service's
            own default "auto" may pick bfloat16).
    """

    def __init__(
        self,
        cache_dir: Path,
        port: int | None = None,
        args: tuple[str, ...] = (),
        *,
        uds: Path | None = None,
        log_path: Path | None = None,
        preset: str = "tiny",
        dtype: str = "float32",
    ) -> None:
        self.uds = uds
        self.port = port if port is not None or uds is not None else free_port()
        self.cache_dir, self.args, self.preset, self.dtype = cache_dir, args, preset, dtype
        self.log_path = log_path or cache_dir / f"server-{self.port or 'uds'}.log"
        self.process: subprocess.Popen[bytes] | None = None
        self.history: list[subprocess.Popen[bytes]] = []

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}" if self.uds is None else "http://localhost"

    def command(self) -> list[str]:
        bind = ["--uds", str(self.uds)] if self.uds is not None else ["--port", str(self.port)]
        return [
            sys.executable, "-m", "reward_service.cli", "serve",
            "--checkpoint", "synthetic:0", "--model-preset", self.preset, "--dtype", self.dtype,
            "--host", "127.0.0.1", "--cache-dir", str(self.cache_dir),
            "--log-level", "warning", "--shutdown-grace-s", "5", *bind, *self.args,
        ]  # fmt: skip

    def start(self, *, wait: bool = True, timeout_s: float = 90.0) -> ServerProcess:
        """Start (again); by default wait for ``/readyz``."""
        assert self.process is None or self.process.poll() is not None, "already running"
        with self.log_path.open("ab") as log:
            log.write(f"--- start {time.strftime('%X')}: {' '.join(self.command())}\n".encode())
            self.process = subprocess.Popen(self.command(), stdout=log, stderr=subprocess.STDOUT)
        self.history.append(self.process)
        if wait:
            try:
                self.wait_ready(timeout_s=timeout_s)
            except BaseException:
                self.stop()  # a `with` block that never started never reaches __exit__
                raise
        return self

    def http(self, timeout: float = 2.0) -> httpx.Client:
        transport = httpx.HTTPTransport(uds=str(self.uds)) if self.uds is not None else None
        return httpx.Client(base_url=self.url, timeout=timeout, transport=transport)

    def wait_ready(self, path: str = "/readyz", timeout_s: float = 90.0) -> None:
        """Poll ``path`` until 200; raise with the server's log if it exits or times out."""
        assert self.process is not None
        deadline = time.monotonic() + timeout_s
        last = "no answer"
        with self.http() as client:
            while time.monotonic() < deadline:
                if self.process.poll() is not None:
                    raise RuntimeError(
                        f"server exited with {self.process.returncode}:\n{self.log_tail()}"
                    )
                if self.uds is not None and not unix_socket_accepts(self.uds):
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
        raise TimeoutError(f"{path} not 200 after {timeout_s} s ({last}):\n{self.log_tail()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def log_tail(self, chars: int = 4000) -> str:
        return self.log()[-chars:]

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int | None:
        """Send ``sig`` (SIGTERM: graceful drain), wait; SIGKILL if it hangs. The exit code."""
        process = self.process
        if process is None:
            return None
        if process.poll() is None:
            process.send_signal(sig)
            try:
                process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout_s)
        return process.returncode

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def unix_socket_accepts(path: Path) -> bool:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        try:
            sock.connect(str(path))
        except OSError:
            return False
    return True
