"""Check, before the model loads, that ``serve`` can listen where it was told.

uvicorn binds only after the lifespan has loaded the weights (minutes for the full model) and
then reports a taken port in a traceback of 25 lines. Binding once here, and closing at once,
finds the common mistakes first and says them in one line naming the flag: a port taken by
another server (``--port``), a socket file where a server still listens (``--uds``). A Unix
socket file nobody listens on is left alone: asyncio replaces such a stale file itself, but it
would just as silently replace a live server's socket, which is why the connect test is here.
A race with a process binding between this check and uvicorn's bind is still reported by
uvicorn.
"""

from __future__ import annotations

import errno
import os
import socket
import stat
from pathlib import Path

from ..errors import ListenAddressError

__all__ = ["check_listen_address"]


def check_listen_address(host: str, port: int, uds: Path | None) -> None:
    """Raise :class:`ListenAddressError` where ``serve`` could not listen.

    Example:
        >>> check_listen_address("127.0.0.1", 0, None)  # port 0: the OS picks a free one
    """
    if uds is not None:
        _check_socket_file(Path(uds))
    elif port != 0:
        _check_port(host, port)


def _check_port(host: str, port: int) -> None:
    try:
        addresses = socket.getaddrinfo(
            host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )
    except socket.gaierror as exc:
        raise ListenAddressError(f"cannot listen on {host}: {exc.strerror}; check --host") from None
    for family, kind, proto, _, address in addresses:
        with socket.socket(family, kind, proto) as sock:
            # as asyncio's create_server binds: the same flags, so what passes here binds there
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                sock.bind(address)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise ListenAddressError(
                        f"port {port} on {host} is already in use (another server?): "
                        "pass a free one with --port, or stop what listens there"
                    ) from None
                raise ListenAddressError(
                    f"cannot listen on {host}:{port}: {exc.strerror}; pass another --port or --host"
                ) from None


def _check_socket_file(path: Path) -> None:
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return
    except OSError as exc:
        message = f"cannot use socket {path}: {exc.strerror}; pass another --uds"
        raise ListenAddressError(message) from None
    if not stat.S_ISSOCK(mode):
        raise ListenAddressError(
            f"{path} exists and is not a socket: pass another path with --uds, or remove it"
        )
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        try:
            sock.connect(str(path))
        except OSError:
            return  # nobody listens: a stale file from a server that died, replaced at bind
    raise ListenAddressError(
        f"socket {path} is in use (a server listens on it): pass another path with --uds, "
        "or stop that server"
    )
