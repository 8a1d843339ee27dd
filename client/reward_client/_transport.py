"""The sync client's own HTTP/1.1 path: kept-alive standard-library ``http.client``
connections, for plain HTTP on TCP or a Unix socket.

Why: a single-env RL loop makes one small call per env step, so what the client spends per
request adds to every step, and ``httpx.Client`` (request and response models, cookies,
redirects, httpcore's pool, h11's state machine) costs several times the CPU that
``http.client`` does for the same exchange. ``python -m bench.rl_loop`` runs the client on
both paths in the same alternating rounds (docs/performance.md, "The RL loop"). The client
keeps httpx for what this does not do: ``https``, a proxy named in the environment, a
``transport=`` given by the caller, and the async twin. Errors are raised as httpx's, so the
client's retries treat both paths alike.

Connections are reused, one request at a time each, several for several threads. One the
server closed while idle (its keep-alive timeout, a restart) is noticed before reuse and
replaced, so a long pause between steps does not cost the next call an error.
"""

from __future__ import annotations

import functools
import http.client
import json
import select
import socket
import threading
import urllib.request
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

import httpx

MAX_IDLE = 8
"""Idle connections kept per address: one per thread that calls concurrently, within reason."""


@dataclass(frozen=True)
class Reply:
    """What the client reads of a response (``httpx.Response`` has the same four)."""

    status_code: int
    headers: http.client.HTTPMessage  # case-insensitive ``get``
    content: bytes

    def json(self) -> Any:
        return json.loads(self.content)


Answer = httpx.Response | Reply
"""A response, from whichever path carried it."""


def handles(base_url: str) -> bool:
    """Whether :class:`KeepAliveConnections` can carry requests to ``base_url`` as httpx
    would: plain HTTP, and no proxy from the environment for its host (httpx honours one)."""
    parts = urlsplit(base_url)
    if parts.scheme != "http":
        return False
    proxies = urllib.request.getproxies_environment()
    if "http" not in proxies and "all" not in proxies:
        return True
    return bool(urllib.request.proxy_bypass(parts.hostname or ""))


@functools.lru_cache(maxsize=64)
def _address(base_url: str) -> tuple[tuple[str, int], str]:
    """A base URL's (host, port) — its connections' key — and ``Host`` header, parsed once: the
    client has a few base URLs and sends every step's call to one of them."""
    parts = urlsplit(base_url)
    return (parts.hostname or "localhost", parts.port or 80), parts.netloc


class _UnixConnection(http.client.HTTPConnection):
    """An ``HTTPConnection`` over a Unix socket (the ``Host`` header is the URL's)."""

    def __init__(self, path: str, host: str, timeout: float | None) -> None:
        super().__init__(host, timeout=timeout)
        self.socket_path = path

    def connect(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(self.timeout)
        try:
            sock.connect(self.socket_path)
        except BaseException:
            sock.close()
            raise
        self.sock = sock


class KeepAliveConnections:
    """Plain-HTTP requests on kept-alive connections to one or more ``http://`` addresses
    (``uds``: every request goes to this Unix socket, as ``httpx.HTTPTransport(uds=...)``)."""

    def __init__(self, timeout: httpx.Timeout, uds: str | None = None) -> None:
        self.timeout, self.uds = timeout, uds
        self._idle: dict[tuple[str, int], list[http.client.HTTPConnection]] = {}
        self._lock = threading.Lock()

    def request(
        self, method: str, base_url: str, path: str, content: bytes | None, headers: dict[str, str]
    ) -> Reply:
        """One exchange with ``base_url`` (``path`` on it) → the whole response; httpx's
        ``TransportError`` s on failure."""
        key, host = _address(base_url)
        connection = self._checkout(key)
        try:
            response = self._exchange(connection, method, path, host, content, headers)
            reply = Reply(response.status, response.headers, response.read())
        except (OSError, http.client.HTTPException) as exc:
            connection.close()
            raise _as_httpx_error(exc, connecting=False) from exc
        except BaseException:
            connection.close()
            raise
        if response.will_close:
            connection.close()
        else:
            self._checkin(key, connection)
        return reply

    def _exchange(
        self,
        connection: http.client.HTTPConnection,
        method: str,
        target: str,
        host: str,
        content: bytes | None,
        headers: dict[str, str],
    ) -> http.client.HTTPResponse:
        if connection.sock is None:
            try:
                connection.connect()
            except OSError as exc:
                raise _as_httpx_error(exc, connecting=True) from exc
        connection.sock.settimeout(self.timeout.read)
        connection.putrequest(method, target, skip_host=True)  # Accept-Encoding: identity
        connection.putheader("Host", host)
        for name, value in headers.items():
            connection.putheader(name, value)
        if content is not None or method == "POST":
            connection.putheader("Content-Length", str(len(content or b"")))
        connection.endheaders(content or None)
        return connection.getresponse()

    def _checkout(self, key: tuple[str, int]) -> http.client.HTTPConnection:
        """An idle connection the server has not closed, else a new (unconnected) one."""
        with self._lock:
            idle = self._idle.get(key, [])
            while idle:
                connection = idle.pop()
                if _still_open(connection):
                    return connection
                connection.close()
        host, port = key
        if self.uds is not None:
            return _UnixConnection(self.uds, host, self.timeout.connect)
        return http.client.HTTPConnection(host, port, timeout=self.timeout.connect)

    def _checkin(self, key: tuple[str, int], connection: http.client.HTTPConnection) -> None:
        with self._lock:
            idle = self._idle.setdefault(key, [])
            if len(idle) < MAX_IDLE:
                idle.append(connection)
                return
        connection.close()

    def close(self) -> None:
        with self._lock:
            connections = [c for idle in self._idle.values() for c in idle]
            self._idle.clear()
        for connection in connections:
            connection.close()


def _still_open(connection: http.client.HTTPConnection) -> bool:
    """An idle connection is readable only once the server has closed it (or broken the
    protocol by talking unasked): either way it cannot carry another request.

    ``poll``, not ``select``: a process with many open files (an RL loop's envs, Ray) has
    sockets numbered past ``select``'s 1024, which would read as closed and cost every call a
    new connection. ``select`` only where there is no ``poll`` (Windows)."""
    sock = connection.sock
    if sock is None:
        return False
    try:
        if hasattr(select, "poll"):
            poller = select.poll()
            poller.register(sock, select.POLLIN)
            return not poller.poll(0)
        readable, _, _ = select.select([sock], [], [], 0)
    except (OSError, ValueError):
        return False
    return not readable


def _as_httpx_error(exc: BaseException, *, connecting: bool) -> httpx.TransportError:
    """The socket's and ``http.client``'s errors as the httpx errors they mean."""
    message = str(exc) or type(exc).__name__
    if isinstance(exc, TimeoutError):
        return (httpx.ConnectTimeout if connecting else httpx.ReadTimeout)(message)
    if connecting:
        return httpx.ConnectError(message)
    if isinstance(exc, http.client.HTTPException):
        return httpx.RemoteProtocolError(message)
    return httpx.ReadError(message)
