"""Real processes for tests: `reward-service serve` subprocesses and nginx, on 127.0.0.1."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class ServerProcess:
    """``reward-service serve`` (tiny synthetic model by default) in a subprocess.

    Args:
        cache_dir: text-feature cache directory (share one to skip the warm-up cost).
        port: TCP port (default: a free one).
        args: extra CLI flags.
    """

    def __init__(
        self,
        cache_dir: Path,
        port: int | None = None,
        args: tuple[str, ...] = (),
        *,
        preset: str = "tiny",
        dtype: str = "float32",
    ) -> None:
        self.port = port or free_port()
        self.preset, self.dtype = preset, dtype
        self.cache_dir = cache_dir
        self.args = args
        self.log_path = cache_dir / f"server-{self.port}.log"
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, *, wait: bool = True, timeout_s: float = 90.0) -> ServerProcess:
        command = [
            sys.executable, "-m", "reward_service.cli", "serve",
            "--checkpoint", "synthetic:0", "--model-preset", self.preset, "--dtype", self.dtype,
            "--host", "127.0.0.1", "--port", str(self.port),
            "--cache-dir", str(self.cache_dir), "--log-level", "warning", *self.args,
        ]  # fmt: skip
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd=REPO)
        if wait:
            self.wait_ready(timeout_s)
        return self

    def wait_ready(self, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            assert self.process is not None
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited {self.process.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.url + "/readyz", timeout=1.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise TimeoutError(f"server on {self.port} not ready in {timeout_s} s:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int | None:
        if self.process is None or self.process.poll() is not None:
            return self.process.returncode if self.process else None
        self.process.send_signal(sig)
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait(5)

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


NGINX_MAIN = """
{user}
worker_processes 1;
pid {prefix}/nginx.pid;
error_log {prefix}/error.log warn;
daemon off;
events {{ worker_connections 256; }}
http {{
    log_format upstream '$request_method $uri $status $upstream_addr';
    access_log {prefix}/access.log upstream;
    client_body_temp_path {prefix}/body;
    proxy_temp_path {prefix}/proxy;
    fastcgi_temp_path {prefix}/fastcgi;
    uwsgi_temp_path {prefix}/uwsgi;
    scgi_temp_path {prefix}/scgi;
    include {site};
}}
"""


def render_nginx_template(template: str, values: dict[str, str]) -> str:
    """What the nginx image's envsubst step does with our template (only ${NAME} forms)."""
    for name, value in values.items():
        template = template.replace("${" + name + "}", value)
    return template


class NginxProcess:
    """nginx with the project's own site template, balancing over ``upstreams``."""

    def __init__(self, prefix: Path, upstreams: list[str], max_body: str = "64m") -> None:
        self.prefix = prefix
        self.port = free_port()
        template = (REPO / "docker/nginx/reward-service.conf.template").read_text()
        servers = "\n    ".join(f"server {u} max_fails=2 fail_timeout=5s;" for u in upstreams)
        site = render_nginx_template(
            template,
            {
                "REWARD_UPSTREAM_SERVERS": servers,
                "REWARD_MAX_BODY": max_body,
                "REWARD_LISTEN": f"127.0.0.1:{self.port}",
            },
        )
        prefix.mkdir(parents=True, exist_ok=True)
        (prefix / "site.conf").write_text(site)
        (prefix / "nginx.conf").write_text(
            NGINX_MAIN.format(
                prefix=prefix,
                site=prefix / "site.conf",
                # as root, workers would drop to "nobody" and lose access to the temp dirs
                user="user root;" if os.geteuid() == 0 else "",
            )
        )
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def command(self, *extra: str) -> list[str]:
        return [
            nginx_binary(),
            "-p",
            str(self.prefix),
            "-c",
            str(self.prefix / "nginx.conf"),
            *extra,
        ]

    def start(self) -> NginxProcess:
        subprocess.run(self.command("-t"), check=True, capture_output=True)
        with (self.prefix / "stderr.log").open("ab") as log:
            self.process = subprocess.Popen(self.command(), stderr=log)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                httpx.get(self.url + "/healthz", timeout=1.0)
                return self
            except httpx.TransportError:
                time.sleep(0.05)
        raise TimeoutError("nginx did not start")

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGQUIT)
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()


def nginx_binary() -> str:
    for candidate in ("/usr/sbin/nginx", "/usr/local/sbin/nginx", "/usr/bin/nginx"):
        if os.path.exists(candidate):
            return candidate
    return "nginx"
