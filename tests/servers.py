"""Real processes for tests: `reward-service serve` subprocesses and nginx, on 127.0.0.1.

The server process lives in the package (``reward_service.testing``) so that the benchmarks use it
without importing the tests; it is re-exported here under its old names.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from http.server import ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx

from reward_service.testing import ServerProcess, free_port, unix_socket_accepts
from tests.paths import REPO

__all__ = [
    "NginxProcess",
    "QuietHTTPServer",
    "ServerProcess",
    "free_port",
    "nginx_binary",
    "render_nginx_template",
    "unix_socket_accepts",
]


class QuietHTTPServer(ThreadingHTTPServer):
    """A stand-in HTTP server (an LLM, a weights mirror) whose clients may hang up on purpose.

    A test that times out or aborts a download leaves the handler writing to a closed socket;
    ``socketserver`` would print that expected ``ConnectionError`` as a traceback into the test
    log. Any other handler error is still printed.
    """

    daemon_threads = True

    def handle_error(self, request: Any, client_address: Any) -> None:
        if isinstance(sys.exc_info()[1], ConnectionError):
            return
        super().handle_error(request, client_address)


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

    def start(self, timeout_s: float = 10.0) -> NginxProcess:
        """Start nginx; wait until ``/healthz`` answers through it (``timeout_s``: longer for
        a slow upstream, such as Serve's proxy on a loaded machine)."""
        subprocess.run(self.command("-t"), check=True, capture_output=True)
        with (self.prefix / "stderr.log").open("ab") as log:
            self.process = subprocess.Popen(self.command(), stderr=log)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                httpx.get(self.url + "/healthz", timeout=max(1.0, timeout_s / 10))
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
