"""Connection-level bounds for the uvicorn server: how many sockets, and how long for headers.

uvicorn (0.56, h11 and httptools alike) starts its only timer, keep-alive, after a response; a
connection that never finishes its request headers — or trickles them a byte at a time, which
cancels that timer — is held for ever, and ``limit_concurrency`` answers 503 only once headers
have arrived, so idle sockets still pile up until the process runs out of file descriptors. This
module adds the two bounds uvicorn lacks, on its own h11 protocol:

* **a connection cap**: a connection accepted beyond ``max_connections`` is answered 503 (the
  error envelope, ``Retry-After``) and closed before anything is read from it; the cap is kept
  below the file-descriptor limit so the accept loop never fails;
* **a header deadline**: from connecting (or from the previous response) a connection has
  ``header_timeout_s`` to deliver complete request headers; past it: 408 and close. The same
  timer closes a connection that keeps sending the body of a request already answered (a 401 or
  413 sent before the body was read);
* **a send deadline**: a client that stops reading its answer (the socket buffer stays full)
  for ``send_timeout_s`` is dropped, with the answer buffered for it (nginx's ``send_timeout``).

Body deadlines and the bytes bodies may hold are the request guard's (``api/guard.py``), which
sees requests; this layer sees only sockets. Repeated log lines (a flood of malformed requests,
accept errors) are collapsed by :class:`RepeatedLogFilter`.
"""

from __future__ import annotations

import asyncio
import logging
import resource
import time
from http import HTTPStatus
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from ..api.errors import STATUS_BY_CODE, error_json, retry_after
from ..config import ConnectionSettings

log = logging.getLogger("reward_service")

ACCEPT_BACKLOG = 64
"""Pending connections the kernel queues for us (uvicorn's default is 2048). asyncio accepts up
to this many in one go before the protocol of any of them can refuse it, and a refused one is
closed three loop turns after its accept (the accept task starts, ``connection_made`` refuses,
the close runs) while every turn accepts another burst: a flood holds up to three bursts of
descriptors at a moment. They are part of the reserve below, so the burst is kept small."""

FD_RESERVE = 64 + 4 * ACCEPT_BACKLOG
"""File descriptors kept free of client connections: weights, caches, logs, LLM calls, and the
accept bursts in flight (three, and one to spare)."""


def _raw_response(code: str, message: str, details: dict[str, Any]) -> bytes:
    """A complete HTTP/1.1 response with the error envelope, for answers sent outside h11's
    request cycle (no request has been parsed, so h11 would refuse to send one)."""
    status = HTTPStatus(STATUS_BY_CODE[code])
    body = error_json(code, message, details)
    head = (
        f"HTTP/1.1 {status.value} {status.phrase}\r\ncontent-type: application/json\r\n"
        f"content-length: {len(body)}\r\nconnection: close\r\n"
    )
    again = retry_after(code)
    if again is not None:
        head += f"retry-after: {again}\r\n"
    return head.encode("ascii") + b"\r\n" + body


def effective_max_connections(configured: int) -> int:
    """``configured``, kept ``FD_RESERVE`` below the file-descriptor limit.

    The soft limit is raised toward the hard one when that makes room (it is often 1024 while
    the hard limit is far higher); only when the hard limit is too low is the cap lowered.
    """
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    needed = configured + FD_RESERVE
    if soft != resource.RLIM_INFINITY and soft < needed:
        raised = needed if hard == resource.RLIM_INFINITY else min(hard, needed)
        if raised > soft:
            resource.setrlimit(resource.RLIMIT_NOFILE, (raised, hard))
            soft = raised
    if soft == resource.RLIM_INFINITY or soft >= needed:
        return configured
    room = max(16, soft - FD_RESERVE)
    log.warning(
        "connections.max_connections %d lowered to %d: the file-descriptor limit is %d "
        "(raise it with `ulimit -n` to allow more)",
        configured,
        room,
        soft,
    )
    return room


def bounded_protocol(settings: ConnectionSettings) -> type[H11Protocol]:
    """uvicorn's h11 protocol with the connection cap and the header deadline of ``settings``.

    Pass it as ``uvicorn.Config(http=...)``; it replaces both built-in HTTP/1.1 protocols.
    """
    max_connections = effective_max_connections(settings.max_connections)
    header_timeout_s = settings.header_timeout_s
    refusal = _raw_response(
        "overloaded",
        f"too many open connections (at most {max_connections}); retry shortly",
        {"max_connections": max_connections},
    )
    too_slow = _raw_response(
        "request_timeout",
        f"the request headers did not arrive within {header_timeout_s:g} s",
        {"header_timeout_s": header_timeout_s},
    )

    send_timeout_s = settings.send_timeout_s

    class BoundedH11Protocol(H11Protocol):
        refused = False
        header_timer: asyncio.TimerHandle | None = None
        send_timer: asyncio.TimerHandle | None = None

        def pause_writing(self) -> None:
            """The client stopped reading (the socket buffer is full): it has
            ``send_timeout_s`` to take more before the connection is dropped (nginx's
            ``send_timeout``), so a reader that never reads holds neither its socket nor the
            answer buffered for it for longer."""
            super().pause_writing()
            if self.send_timer is None:
                self.send_timer = self.loop.call_later(send_timeout_s, self._send_timeout)

        def resume_writing(self) -> None:
            self._cancel_send_timer()
            super().resume_writing()

        def _cancel_send_timer(self) -> None:
            if self.send_timer is not None:
                self.send_timer.cancel()
                self.send_timer = None

        def _send_timeout(self) -> None:
            self.send_timer = None
            log.info("client read nothing for %g s; connection dropped", send_timeout_s)
            self.transport.abort()  # discards the buffered answer; connection_lost follows

        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            if len(self.connections) >= max_connections:
                self.refused = True
                assert isinstance(transport, asyncio.Transport)
                transport.write(refusal)
                transport.close()
                return
            super().connection_made(transport)  # type: ignore[arg-type]
            self._arm_header_timer()

        def connection_lost(self, exc: Exception | None) -> None:
            if self.refused:
                return
            self._cancel_header_timer()
            self._cancel_send_timer()
            super().connection_lost(exc)

        def data_received(self, data: bytes) -> None:
            if self.refused:
                return
            super().data_received(data)
            if self._request_started():
                self._cancel_header_timer()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing() and not self._request_started():
                self._arm_header_timer()

        def _request_started(self) -> bool:
            """Headers of a request are in and it is not answered yet (the app owns it now)."""
            return self.conn.their_state is not h11.IDLE and self.conn.our_state is not h11.DONE

        def _arm_header_timer(self) -> None:
            self._cancel_header_timer()
            self.header_timer = self.loop.call_later(header_timeout_s, self._header_timeout)

        def _cancel_header_timer(self) -> None:
            if self.header_timer is not None:
                self.header_timer.cancel()
                self.header_timer = None

        def _header_timeout(self) -> None:
            self.header_timer = None
            if self.transport.is_closing() or self._request_started():
                return
            if self.conn.their_state is h11.IDLE and self.conn.our_state is h11.IDLE:
                self.transport.write(too_slow)  # no answer yet: say why it closes
            self.transport.close()  # else: answered, and the client is still sending its body

    return BoundedH11Protocol


class RepeatedLogFilter(logging.Filter):
    """Let each distinct log message through once per ``window_s``; count the rest.

    A hostile client can make uvicorn log a warning per malformed request and asyncio an error
    (with traceback) per failed accept; at network speed that fills disks and drowns real
    errors. The first record of each message template passes; repeats within the window are
    dropped, and the first record after the window says how many were dropped. At most
    ``max_templates`` templates are tracked (the rest share one slot), so the filter's memory is
    bounded too.
    """

    def __init__(self, window_s: float = 60.0, max_templates: int = 256) -> None:
        super().__init__()
        self.window_s = window_s
        self.max_templates = max_templates
        self._seen: dict[tuple[str, str], tuple[float, int]] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, str(record.msg))
        if key not in self._seen and len(self._seen) >= self.max_templates:
            key = ("", "")
        now = time.monotonic()
        since, dropped = self._seen.get(key, (-float("inf"), 0))
        if now - since < self.window_s:
            self._seen[key] = (since, dropped + 1)
            return False
        self._seen[key] = (now, 0)
        if dropped:
            record.msg = f"{record.msg} [{dropped} more like this in the last {self.window_s:g} s]"
        return True


def install_repeated_log_filter(window_s: float = 60.0) -> RepeatedLogFilter:
    """Attach one :class:`RepeatedLogFilter` to the loggers a hostile client can drive."""
    flood_filter = RepeatedLogFilter(window_s)
    for name in ("uvicorn.error", "asyncio"):
        logging.getLogger(name).addFilter(flood_filter)
    return flood_filter
