"""Every wire block of the two formats: frames and embedding windows in, float32 results out.

* JSON (``application/json``): frames as base64 PNG/JPEG (decoded with OpenCV) or base64 raw
  RGB bytes with an explicit shape; results as nested lists.
* msgpack (``application/msgpack``), for trainers: frames as raw bytes — ideally one contiguous
  block ``{"data": <N·H·W·3 bytes>, "shape": [N, H, W, 3]}`` that becomes an array without a copy —
  and results as little-endian float32 byte blocks with their shapes. No base64, no per-pixel
  Python work.

Image headers are read *before* decoding, so a tiny PNG that claims 100 000×100 000 pixels (a
decompression bomb) is refused without allocating anything; the sizes of *all* of a request's
frames are summed against a per-request pixel budget before the first one is decoded (a 600-byte
JPEG may declare 4096×4096, and the decoder fills in the missing scan). Each decoded frame is
handed to ``fit`` (the model's resize) at once, so a request holds at most one full-size frame
at a time, never a stack of them.

Embedding windows (the video reward's input) arrive as one float32 block ``{"data", "shape":
[B, T, E]}`` in msgpack or as nested lists in JSON; both become float32 [B, T, E]
(:func:`decode_embedding_windows`, :func:`embedding_windows_from_lists`). Every float32 result
block is built by :func:`float32_field`. Raw bytes become arrays in one place,
:func:`block_array`, which checks the byte count against the shape.

msgpack is unpacked with limits on every array, map, string and byte string, so a body of two
million one-byte items is refused from the first length header instead of becoming two million
Python objects.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import struct
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import msgpack
import numpy as np
from numpy.typing import DTypeLike

from ..errors import InvalidInputError, PayloadTooLargeError
from ..options import MAX_JPEG_SCANS
from .msgpack_scan import scan_msgpack

MEDIA_JSON = "application/json"
MEDIA_MSGPACK = "application/msgpack"
MSGPACK_ALIASES = frozenset({MEDIA_MSGPACK, "application/x-msgpack", "application/vnd.msgpack"})
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
JPEG_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def media_type(header: str | None) -> str:
    """The bare media type of a Content-Type / Accept value, lowercased."""
    return (header or "").split(";")[0].strip().lower()


def wants_msgpack(accept: str | None) -> bool:
    """True when the Accept header asks for msgpack (JSON otherwise)."""
    return any(media_type(part) in MSGPACK_ALIASES for part in (accept or "").split(","))


DATA_URI_MEDIA_TYPES: dict[str, frozenset[str]] = {
    "png": frozenset({"image/png", "image/*", ""}),
    "jpeg": frozenset({"image/jpeg", "image/jpg", "image/pjpeg", "image/*", ""}),
    "raw": frozenset({"application/octet-stream", ""}),
}
"""The data-URI media types each frame key takes (``""``: ``data:;base64,...``)."""

KEY_OF_MEDIA_TYPE = {"image/png": "png", "image/jpeg": "jpeg", "image/jpg": "jpeg"}


def strip_data_uri(text: str, kind: str, field: str) -> str:
    """The base64 payload of a data URI (``data:image/png;base64,...``, what a browser's
    ``FileReader.readAsDataURL`` and ``canvas.toDataURL`` give), else ``text`` unchanged.

    A data URI is accepted under a key when its media type is that key's (or generic); one of
    the other image format is refused naming the right key, and anything else naming what is
    accepted, so a frame is never decoded as a format its sender did not mean.
    """
    if not text.startswith("data:"):
        return text
    header, comma, payload = text.partition(",")
    params = [part.strip().lower() for part in header[len("data:") :].split(";")]
    media = params[0][:64]  # quoted in the message: bounded
    if not comma or "base64" not in params[1:]:
        raise InvalidInputError(
            f"{field}: a data URI must carry base64 data (data:{media or 'image/png'};base64,...)",
            details={"field": field},
        )
    if media not in DATA_URI_MEDIA_TYPES[kind]:
        right = KEY_OF_MEDIA_TYPE.get(media)
        fix = (
            f"send it under the {right!r} key"
            if right is not None
            else "frames are PNG, JPEG or raw RGB bytes"
        )
        raise InvalidInputError(
            f"{field} is a data URI of {media!r}: {fix}",
            details={"field": field, "media_type": media},
        )
    return payload


def b64decode(text: str, field: str) -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InvalidInputError(f"{field} is not valid base64", details={"field": field}) from exc


def sniff_image(data: bytes) -> str | None:
    """``"png"`` or ``"jpeg"`` from a file's first bytes (its magic number), else ``None``."""
    if data.startswith(PNG_SIGNATURE[:4]):
        return "png"
    if data.startswith(JPEG_MAGIC):
        return "jpeg"
    return None


def _not_a(kind: str, data: bytes, field: str) -> InvalidInputError:
    """The refusal of bytes that are not the ``kind`` their key says; names the right key when
    the bytes are the other image format (a JPEG under ``png`` is an easy slip)."""
    message = f"{field} is not a {kind.upper()} file"
    details: dict[str, Any] = {"field": field}
    actual = sniff_image(data)
    if actual is not None and actual != kind:
        message += f": its bytes are a {actual.upper()}; send it under the {actual!r} key"
        details["detected"] = actual
    return InvalidInputError(message, details=details)


def image_size(
    data: bytes, kind: str, field: str, max_jpeg_scans: int = MAX_JPEG_SCANS
) -> tuple[int, int]:
    """(height, width) from a PNG/JPEG header, without decoding the pixels; a JPEG's scans are
    counted on the way (:func:`jpeg_size`)."""
    if kind == "png":
        if len(data) < 24 or not data.startswith(PNG_SIGNATURE) or data[12:16] != b"IHDR":
            raise _not_a(kind, data, field)
        width, height = struct.unpack(">II", data[16:24])
        return height, width
    if not data.startswith(b"\xff\xd8"):
        raise _not_a(kind, data, field)
    return jpeg_size(data, field, max_jpeg_scans)


def jpeg_size(data: bytes, field: str, max_scans: int) -> tuple[int, int]:
    """(height, width) of a JPEG from its frame header, after a walk over every marker that
    counts the start-of-scan ones and refuses more than ``max_scans``.

    The entropy-coded data after each scan header is skipped with ``bytes.find`` (a marker is
    0xFF followed by anything but a stuffed 0x00, a restart marker or fill), so the walk costs a
    step per 0xFF byte, not per byte.

    Raises:
        PayloadTooLargeError: more scans than ``max_scans`` (``limits.max_jpeg_scans``).
        InvalidInputError: no frame header before the first scan or the end.
    """
    size: tuple[int, int] | None = None
    scans = 0
    offset = 2
    while offset + 4 <= len(data):
        if data[offset] != 0xFF:
            offset += 1
            continue
        marker = data[offset + 1]
        if marker in (0xD8, 0x01, 0xFF) or 0xD0 <= marker <= 0xD7:
            offset += 1 if marker == 0xFF else 2
            continue
        if marker == 0xD9:  # end of image
            break
        (length,) = struct.unpack(">H", data[offset + 2 : offset + 4])
        if marker in JPEG_SOF_MARKERS and size is None and offset + 9 <= len(data):
            height, width = struct.unpack(">HH", data[offset + 5 : offset + 9])
            size = (height, width)
        offset += 2 + length
        if marker != 0xDA:
            continue
        if size is None:
            break  # a scan before any frame header: refused below
        scans += 1
        if scans > max_scans:
            raise PayloadTooLargeError(
                f"{field}: the JPEG holds more than {max_scans} scans; at most {max_scans} are "
                "allowed (limits.max_jpeg_scans)",
                details={"field": field, "max": max_scans},
            )
        while True:  # the entropy-coded segment: up to the next real marker
            offset = data.find(b"\xff", offset)
            if offset < 0 or offset + 1 >= len(data):
                return size
            follower = data[offset + 1]
            if follower == 0x00 or 0xD0 <= follower <= 0xD7 or follower == 0xFF:
                offset += 1 if follower == 0xFF else 2
                continue
            break
    if size is None:
        raise InvalidInputError(f"{field}: JPEG has no frame header", details={"field": field})
    return size


def check_pixels(height: int, width: int, max_pixels: int, field: str) -> None:
    if height < 1 or width < 1:
        raise InvalidInputError(f"{field} has an empty side ({height}×{width})")
    if height * width > max_pixels:
        raise PayloadTooLargeError(
            f"{field} is {height}×{width} pixels; at most {max_pixels} are allowed",
            details={"field": field, "height": height, "width": width, "max": max_pixels},
        )


def decode_image(
    data: bytes, kind: str, max_pixels: int, field: str, max_jpeg_scans: int = MAX_JPEG_SCANS
) -> np.ndarray:
    """PNG/JPEG bytes → uint8 RGB [H, W, 3] (gray and alpha images are converted)."""
    height, width = image_size(data, kind, field, max_jpeg_scans)
    check_pixels(height, width, max_pixels, field)
    return _imdecode(data, kind, field)


def _imdecode(data: bytes, kind: str, field: str) -> np.ndarray:
    """Header-checked PNG/JPEG bytes → uint8 RGB [H, W, 3]."""
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InvalidInputError(f"{field}: cannot decode the {kind.upper()} image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_raw(data: bytes, shape: Any, max_pixels: int, field: str) -> np.ndarray:
    """Raw RGB bytes + [H, W, 3] (or [N, H, W, 3]) → a uint8 array viewing the bytes."""
    check_raw_shape(shape, field)
    check_pixels(shape[-3], shape[-2], max_pixels, field)
    return block_array(data, shape, np.uint8, field)


def block_array(data: bytes, shape: Sequence[int], dtype: DTypeLike, field: str) -> np.ndarray:
    """Bytes + an already checked shape → an array viewing the bytes (no copy).

    Raises:
        InvalidInputError: the byte count is not exactly the shape's.
    """
    itemsize = np.dtype(dtype).itemsize
    expected = math.prod(shape) * itemsize  # exact: np.prod wraps around at 2**63
    if len(data) != expected:
        raise InvalidInputError(
            f"{field}: {len(data)} bytes do not match shape {list(shape)} ({expected} bytes)",
            details={"field": field, "bytes": len(data), "expected": expected},
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def _is_int_shape(shape: Any, ndims: Collection[int]) -> bool:
    return (
        isinstance(shape, list | tuple)
        and len(shape) in ndims
        and all(isinstance(s, int) and not isinstance(s, bool) for s in shape)
    )


def _check_no_empty_dimension(shape: Sequence[int], field: str) -> None:
    if any(s < 1 for s in shape):
        raise InvalidInputError(f"{field}: shape {list(shape)} has an empty dimension")


def check_raw_shape(shape: Any, field: str) -> None:
    """[H, W, 3] or [N, H, W, 3] positive integers."""
    if not _is_int_shape(shape, (3, 4)):
        raise InvalidInputError(f"{field}: shape must be [H, W, 3] or [N, H, W, 3] integers")
    if shape[-1] != 3:
        raise InvalidInputError(f"{field}: frames must have 3 channels (RGB), got shape {shape}")
    _check_no_empty_dimension(shape, field)


def decode_embedding_windows(value: Any, max_windows: int) -> np.ndarray:
    """A msgpack ``{"data": <B·T·E float32 bytes>, "shape": [B, T, E]}`` block → float32
    [B, T, E] viewing the bytes; more than ``max_windows`` windows is a 413."""
    field = "embeddings"
    if not isinstance(value, dict) or not isinstance(value.get("data"), bytes):
        raise InvalidInputError(f'{field} must be {{"data": <float32 bytes>, "shape": [B, T, E]}}')
    shape = value.get("shape")
    if not isinstance(shape, list) or not _is_int_shape(shape, (3,)):
        raise InvalidInputError(f"{field}.shape must be [B, T, E]")
    _check_no_empty_dimension(shape, field)
    if shape[0] > max_windows:
        raise PayloadTooLargeError(
            f"{shape[0]} windows in one request; at most {max_windows} are allowed",
            details={"windows": shape[0], "max": max_windows},
        )
    return block_array(value["data"], shape, "<f4", field)


def embedding_windows_from_lists(windows: list[list[list[float]]]) -> np.ndarray:
    """The JSON form of embedding windows (nested lists, already bounded by the schema) →
    float32 [B, T, E]; ragged windows or rows are refused."""
    lengths = {len(window) for window in windows}
    widths = {len(row) for window in windows for row in window}
    if len(lengths) != 1 or len(widths) != 1:
        raise InvalidInputError("every window must have the same T and every row the same E")
    return np.asarray(windows, dtype=np.float32)


@dataclass(frozen=True)
class EncodedFrame:
    """One frame's bytes and its size from the header (nothing decoded yet)."""

    kind: str  # "png", "jpeg" or "raw"
    data: bytes
    height: int
    width: int
    shape: Any
    field: str


def read_frame(
    frame: dict[str, Any], max_pixels: int, field: str, max_jpeg_scans: int = MAX_JPEG_SCANS
) -> EncodedFrame:
    """A frame dict (bytes from msgpack, base64 text from JSON) → its bytes and header size,
    refusing a frame over ``max_pixels`` before anything is decoded."""
    kinds = [kind for kind in ("png", "jpeg", "raw") if frame.get(kind) is not None]
    if len(kinds) != 1:
        raise InvalidInputError(f"{field} needs exactly one of png, jpeg or raw")
    kind = kinds[0]
    value = frame[kind]
    where = f"{field}.{kind}"
    data = b64decode(strip_data_uri(value, kind, where), where) if isinstance(value, str) else value
    if not isinstance(data, bytes | bytearray | memoryview):
        raise InvalidInputError(f"{field}.{kind} must be bytes or base64 text")
    data = bytes(data)
    shape: Any = frame.get("shape")
    if kind == "raw":
        check_raw_shape(shape, field)
        if len(shape) != 3:
            raise InvalidInputError(f"{field}: a single raw frame needs shape [H, W, 3]")
        height, width = shape[0], shape[1]
    else:
        height, width = image_size(data, kind, field, max_jpeg_scans)
    check_pixels(height, width, max_pixels, field)
    return EncodedFrame(kind, data, height, width, shape, field)


def decode_encoded(frame: EncodedFrame, max_pixels: int) -> np.ndarray:
    if frame.kind == "raw":
        return decode_raw(frame.data, frame.shape, max_pixels, frame.field)
    return _imdecode(frame.data, frame.kind, frame.field)  # read_frame checked its header


def decode_frame(frame: dict[str, Any], max_pixels: int, field: str) -> np.ndarray:
    """One frame dict with bytes (msgpack) or base64 text (JSON) values → uint8 [H, W, 3]."""
    return decode_encoded(read_frame(frame, max_pixels, field), max_pixels)


def check_request_pixels(total: int, max_request_pixels: int | None) -> None:
    """All frames of one request together, from their headers: decoding costs time and memory
    by the decoded size, not by the bytes sent."""
    if max_request_pixels is not None and total > max_request_pixels:
        raise PayloadTooLargeError(
            f"the request's frames hold {total} pixels in all; at most {max_request_pixels} are "
            "allowed per request (limits.max_request_pixels)",
            details={"pixels": total, "max": max_request_pixels},
        )


EMPTY_FRAME = EncodedFrame("raw", b"", 0, 0, None, "")


def is_raw_block(frames: Any) -> bool:
    """Whether a ``frames`` value is one raw msgpack block (decoding it is a zero-copy view)."""
    return isinstance(frames, dict)


def decode_frames(
    frames: Any,
    max_pixels: int,
    max_frames: int,
    *,
    max_request_pixels: int | None = None,
    fit: Callable[[np.ndarray], np.ndarray] | None = None,
    max_jpeg_scans: int = MAX_JPEG_SCANS,
) -> np.ndarray | list[np.ndarray]:
    """A msgpack ``frames`` value (block or list) or JSON frame dicts → uint8 frames.

    Every frame's size is read from its header and the request's total checked against
    ``max_request_pixels`` before any pixel is decoded; ``fit`` (e.g. the model's resize) is
    applied to each frame as soon as it is decoded, so full-size frames are never stacked.
    A raw block stays a zero-copy view of the body (its size is bounded by the body's).
    """
    if is_raw_block(frames):
        data = frames.get("data")
        if not isinstance(data, bytes):
            raise InvalidInputError("frames.data must be raw bytes")
        shape = frames.get("shape")
        if not isinstance(shape, list) or len(shape) != 4:
            raise InvalidInputError("frames.shape must be [N, H, W, 3]")
        check_frame_count(shape[0] if isinstance(shape[0], int) else 0, max_frames)
        block = decode_raw(data, shape, max_pixels, "frames")
        check_request_pixels(shape[0] * shape[1] * shape[2], max_request_pixels)
        return block
    if not isinstance(frames, list) or not frames:
        raise InvalidInputError("frames must be a non-empty list (or a raw block in msgpack)")
    check_frame_count(len(frames), max_frames)
    encoded = []
    for index, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise InvalidInputError(f"frames[{index}] must be an object")
        encoded.append(read_frame(frame, max_pixels, f"frames[{index}]", max_jpeg_scans))
    check_request_pixels(sum(f.height * f.width for f in encoded), max_request_pixels)
    decoded = []
    for index, item in enumerate(encoded):
        array = decode_encoded(item, max_pixels)
        decoded.append(fit(array) if fit is not None else array)
        encoded[index] = EMPTY_FRAME  # drop the encoded bytes as soon as they are decoded
    return decoded


def check_frame_count(count: int, max_frames: int) -> None:
    if count < 1:
        raise InvalidInputError("no frames given: the batch is empty")
    if count > max_frames:
        raise PayloadTooLargeError(
            f"{count} frames in one request; at most {max_frames} are allowed",
            details={"frames": count, "max": max_frames},
        )


@dataclass(frozen=True)
class MsgpackLimits:
    """Largest array, map, string and byte string a msgpack body may hold (each, not in all).

    The unpacker refuses a container from its length header, before building any of its items;
    ``max_objects`` bounds them all together and ``keys`` names the top-level fields, both
    checked by :func:`~reward_service.api.msgpack_scan.scan_msgpack` before anything is built.
    """

    max_array_len: int = 4096
    max_map_len: int = 64
    max_str_len: int = 1024 * 1024
    max_bin_len: int = 64 * 1024 * 1024
    max_objects: int = 65536
    keys: frozenset[str] | None = None


def unpack_msgpack(body: bytes, limits: MsgpackLimits | None = None) -> dict[str, Any]:
    """Parse a msgpack body into a dict (raw bytes stay bytes, strings become str)."""
    limits = limits or MsgpackLimits()
    scan_msgpack(body, limits.max_objects, limits.keys)
    try:
        value = msgpack.unpackb(
            body,
            raw=False,
            strict_map_key=True,
            max_array_len=limits.max_array_len,
            max_map_len=limits.max_map_len,
            max_str_len=limits.max_str_len,
            max_bin_len=limits.max_bin_len,
            max_ext_len=0,
        )
    except ValueError as exc:
        if "exceeds max_" in str(exc):  # msgpack names the limit: "5000 exceeds max_array_len"
            raise PayloadTooLargeError(
                f"msgpack body holds a container over the limit: {exc}",
                details={"max_array_len": limits.max_array_len, "max_map_len": limits.max_map_len},
            ) from exc
        raise InvalidInputError(f"body is not valid msgpack: {exc}") from exc
    except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise InvalidInputError(f"body is not valid msgpack: {exc}") from exc
    if not isinstance(value, dict):
        raise InvalidInputError("msgpack body must be a map")
    return value


def check_json_values(body: bytes, max_values: int) -> None:
    """Refuse a JSON body with more than about ``max_values`` values, before parsing it.

    Parsing builds every value of a body before the schema's list lengths are checked, so two
    million ``{}`` in 6 MB cost hundreds of MB and seconds. Every value after the first in an
    array or object follows a comma, so the comma count bounds the values (commas inside
    strings only make it stricter); counting them is a memchr-speed scan.
    """
    commas = body.count(b",")
    if commas > max_values:
        raise PayloadTooLargeError(
            f"the JSON body holds more than {commas} values; at most {max_values} are allowed "
            "here (send fewer list items, or the binary msgpack form)",
            details={"values": commas, "max": max_values},
        )


def float32_block(array: np.ndarray) -> bytes:
    """Little-endian float32 bytes of an array (the msgpack result encoding)."""
    return np.ascontiguousarray(array, dtype="<f4").tobytes()


def float32_field(array: np.ndarray | None) -> dict[str, Any] | None:
    """A msgpack result field: ``{"data": <float32 bytes>, "shape": [...], "dtype": "<f4"}``
    (``None`` stays ``None``: an output that was not asked for)."""
    if array is None:
        return None
    return {"data": float32_block(array), "shape": list(array.shape), "dtype": "<f4"}


def uint16_field(array: np.ndarray) -> dict[str, Any]:
    """A msgpack result field of small indices: ``{"data": <uint16 bytes>, "shape", "dtype":
    "<u2"}`` (the top words' positions; a float32 block would double their size)."""
    block = np.ascontiguousarray(array, dtype="<u2")
    return {"data": block.tobytes(), "shape": list(block.shape), "dtype": "<u2"}


def pack_msgpack(payload: dict[str, Any]) -> bytes:
    return msgpack.packb(payload, use_bin_type=True)


def _json(value: Any) -> str:
    return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


def dump_json(payload: dict[str, Any]) -> bytes:
    """``payload`` as the bytes Starlette's ``JSONResponse`` would send, built one top-level
    list item at a time.

    The C encoder holds the GIL for a whole ``json.dumps`` call, so dumping a 10 MB answer in
    one call on a worker thread would still stop the event loop for all of it; between items
    the thread yields the GIL (every 5 ms), and the loop keeps answering.
    """
    parts = []
    for key, value in payload.items():
        if isinstance(value, list) and len(value) > 1:
            dumped = "[" + ",".join(_json(item) for item in value) + "]"
        else:
            dumped = _json(value)
        parts.append(_json(key) + ":" + dumped)
    return ("{" + ",".join(parts) + "}").encode("utf-8")
