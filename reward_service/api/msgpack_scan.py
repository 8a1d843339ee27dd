"""A walk over a msgpack body's headers that counts its objects before any is built.

msgpack's own limits bound each container (``max_array_len`` ...), not their sum: 4096 arrays of
4096 empty arrays is 16.8 MB of one-byte headers that unpack into 16.7 million Python lists,
holding the GIL for seconds and a gigabyte of memory before the schema can refuse them. This
walk reads only the type bytes and lengths (strings and byte blocks are skipped by their length,
so a frames block costs one step), stops as soon as ``max_objects`` is passed, and checks the
top-level map's keys on the way, so an unknown field is refused before its value is looked at.
Its cost is bounded by ``max_objects`` steps whatever the body holds.
"""

from __future__ import annotations

import struct
from collections.abc import Collection

from ..errors import InvalidInputError, PayloadTooLargeError

# Bytes after the type byte that a scalar, string, byte block or extension occupies, by type
# byte; containers and variable-length types are handled in ``_step``.
_FIXED = {
    0xC0: 0,
    0xC2: 0,
    0xC3: 0,
    0xCA: 4,
    0xCB: 8,
    0xCC: 1,
    0xCD: 2,
    0xCE: 4,
    0xCF: 8,
    0xD0: 1,
    0xD1: 2,
    0xD2: 4,
    0xD3: 8,
    0xD4: 2,
    0xD5: 3,
    0xD6: 5,
    0xD7: 9,
    0xD8: 17,
}
# type byte → (bytes of the length, bytes after the length besides the payload): str, bin, ext
_SIZED = {
    0xD9: (1, 0),
    0xDA: (2, 0),
    0xDB: (4, 0),
    0xC4: (1, 0),
    0xC5: (2, 0),
    0xC6: (4, 0),
    0xC7: (1, 1),
    0xC8: (2, 1),
    0xC9: (4, 1),
}
_CONTAINERS = {0xDC: (2, 1), 0xDD: (4, 1), 0xDE: (2, 2), 0xDF: (4, 2)}  # (length bytes, items each)
_UNSIGNED = {1: ">B", 2: ">H", 4: ">I"}


class _Truncated(Exception):
    """The body ends inside an object (msgpack's own parse names the error)."""


def _read_length(body: bytes, offset: int, size: int) -> int:
    if offset + size > len(body):
        raise _Truncated
    return struct.unpack_from(_UNSIGNED[size], body, offset)[0]


def _step(body: bytes, offset: int) -> tuple[int, int]:
    """(offset after the object's header and inline payload, items its container adds)."""
    if offset >= len(body):
        raise _Truncated
    kind = body[offset]
    if kind <= 0x7F or kind >= 0xE0:  # fixints
        return offset + 1, 0
    if kind <= 0x8F:  # fixmap
        return offset + 1, 2 * (kind & 0x0F)
    if kind <= 0x9F:  # fixarray
        return offset + 1, kind & 0x0F
    if kind <= 0xBF:  # fixstr
        return offset + 1 + (kind & 0x1F), 0
    if kind in _FIXED:
        return offset + 1 + _FIXED[kind], 0
    if kind in _SIZED:
        size, extra = _SIZED[kind]
        return offset + 1 + size + extra + _read_length(body, offset + 1, size), 0
    if kind in _CONTAINERS:
        size, each = _CONTAINERS[kind]
        return offset + 1 + size, each * _read_length(body, offset + 1, size)
    raise _Truncated  # 0xC1 is never used: msgpack's parse refuses it


def _refuse_count(max_objects: int) -> PayloadTooLargeError:
    return PayloadTooLargeError(
        f"the msgpack body holds more than {max_objects} objects; at most {max_objects} are "
        "allowed here (send frames as one raw block, or fewer list items)",
        details={"max_objects": max_objects},
    )


def scan_msgpack(body: bytes, max_objects: int, keys: Collection[str] | None = None) -> None:
    """Refuse a body that is not one map, holds more than ``max_objects`` objects, or (with
    ``keys``) has a top-level key outside ``keys`` — all before any object is built.

    A body that ends early or holds an invalid type byte passes: the real parse that follows
    refuses it with msgpack's own message.

    Raises:
        InvalidInputError: not a map, a non-string key or an unknown key at the top level.
        PayloadTooLargeError: more than ``max_objects`` objects.
    """
    if not body or not (0x80 <= body[0] <= 0x8F or body[0] in (0xDE, 0xDF)):
        raise InvalidInputError("msgpack body must be a map")
    if max_objects < 1:
        raise _refuse_count(max_objects)
    try:
        offset, pending = _step(body, 0)
        count = 1
        for _ in range(pending // 2):
            if count >= max_objects:  # the key and its value would pass the bound
                raise _refuse_count(max_objects)
            offset = _check_key(body, offset, keys)
            count += 1
            left = 1  # the value: walk until it and everything inside it are passed
            while left:
                offset, items = _step(body, offset)
                left += items - 1
                count += 1
                if count > max_objects:
                    raise _refuse_count(max_objects)
    except _Truncated:
        return


def _check_key(body: bytes, offset: int, keys: Collection[str] | None) -> int:
    start = offset
    end, items = _step(body, offset)
    kind = body[start]
    if items or not (0xA0 <= kind <= 0xBF or kind in (0xD9, 0xDA, 0xDB)):
        raise InvalidInputError("msgpack body's keys must be strings")
    if keys is None:
        return end
    header = 1 if kind <= 0xBF else 1 + {0xD9: 1, 0xDA: 2, 0xDB: 4}[kind]
    name = body[start + header : end].decode("utf-8", "replace")
    if name not in keys:
        shown = name[:64]
        raise InvalidInputError(
            f"unknown field {shown!r}; valid fields: {', '.join(sorted(keys))}",
            details={"field": shown, "allowed": sorted(keys)},
        )
    return end
