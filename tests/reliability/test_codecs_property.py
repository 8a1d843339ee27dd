"""Property tests of the wire codecs (``reward_service/api/codecs.py``) and the client's encoder.

Random frames, images, headers, dicts and arrays: decoding round-trips exactly where it should,
image headers are read right without decoding, and nothing but the two documented input errors
(``InvalidInputError`` → 422, ``PayloadTooLargeError`` → 413) ever escapes a decoder.
"""

from __future__ import annotations

import base64
import struct
import zlib
from dataclasses import dataclass
from typing import Any

import cv2
import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from reward_client import _wire
from reward_service.api import codecs
from reward_service.api.convert import MSGPACK, rewards_payload
from reward_service.api.msgpack_scan import scan_msgpack
from reward_service.api.schemas import RewardsRequest, RewardsTask
from reward_service.engine import RewardResult
from reward_service.errors import InvalidInputError, PayloadTooLargeError

pytestmark = pytest.mark.slow

INPUT_ERRORS = (InvalidInputError, PayloadTooLargeError)
MAX_PIXELS = 4096 * 4096
FAST = settings(max_examples=120, deadline=None, database=None, derandomize=True)
SLOWER = settings(max_examples=40, deadline=None, database=None, derandomize=True)

sides = st.integers(1, 64)


@st.composite
def images(draw: st.DrawFn, max_side: int = 64) -> np.ndarray:
    height, width = draw(st.integers(1, max_side)), draw(st.integers(1, max_side))
    return draw(arrays(np.uint8, (height, width, 3)))


def encode(image_rgb: np.ndarray, ext: str, *params: int) -> bytes:
    ok, buffer = cv2.imencode(ext, cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), list(params))
    assert ok
    return buffer.tobytes()


# --------------------------------------------------------------------------- raw frames


@FAST
@given(height=sides, width=sides, count=st.integers(0, 3), data=st.data())
def test_codecs_raw_frames_round_trip(height: int, width: int, count: int, data: st.DataObject):
    shape = [height, width, 3] if count == 0 else [count, height, width, 3]
    payload = data.draw(st.binary(min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))
    decoded = codecs.decode_raw(payload, shape, MAX_PIXELS, "frames")
    assert decoded.dtype == np.uint8 and list(decoded.shape) == shape
    assert decoded.tobytes() == payload
    if count == 0:  # the same frame as bytes (msgpack) and as base64 text (JSON)
        for value in (payload, base64.b64encode(payload).decode()):
            frame = codecs.decode_frame({"raw": value, "shape": shape}, MAX_PIXELS, "f")
            np.testing.assert_array_equal(frame, decoded)


@FAST
@given(height=sides, width=sides, extra=st.integers(-5, 5).filter(bool))
def test_codecs_raw_frames_with_the_wrong_byte_count_are_invalid_input(height, width, extra):
    size = max(0, height * width * 3 + extra)
    with pytest.raises(InvalidInputError, match="do not match"):
        codecs.decode_raw(bytes(size), [height, width, 3], MAX_PIXELS, "f")


# --------------------------------------------------------------------------- PNG / JPEG


@SLOWER
@given(image=images(), compression=st.integers(0, 9))
def test_codecs_png_decodes_exactly(image: np.ndarray, compression: int):
    data = encode(image, ".png", cv2.IMWRITE_PNG_COMPRESSION, compression)
    assert codecs.image_size(data, "png", "f") == image.shape[:2]
    np.testing.assert_array_equal(codecs.decode_image(data, "png", MAX_PIXELS, "f"), image)
    text = base64.b64encode(data).decode()
    np.testing.assert_array_equal(codecs.decode_frame({"png": text}, MAX_PIXELS, "f"), image)


@SLOWER
@given(image=images())
def test_codecs_gray_png_becomes_rgb(image: np.ndarray):
    gray = image[..., 0]
    ok, buffer = cv2.imencode(".png", gray)
    assert ok
    decoded = codecs.decode_image(buffer.tobytes(), "png", MAX_PIXELS, "f")
    assert decoded.shape == (*gray.shape, 3)
    np.testing.assert_array_equal(decoded, np.repeat(gray[..., None], 3, axis=2))


@SLOWER
@given(
    image=images(),
    quality=st.integers(5, 100),
    progressive=st.booleans(),
    segments=st.lists(
        st.tuples(st.sampled_from([0xE1, 0xE2, 0xEE, 0xFE]), st.binary(max_size=80)), max_size=3
    ),
)
@example(image=np.zeros((7, 9, 3), np.uint8), quality=90, progressive=False, segments=[])
def test_codecs_jpeg_size_is_read_from_the_header(image, quality, progressive, segments):
    """Baseline and progressive JPEGs, with extra APPn/COM segments (whose payloads may hold
    0xFF bytes that look like markers) in front of the frame header."""
    data = encode(
        image,
        ".jpg",
        cv2.IMWRITE_JPEG_QUALITY,
        quality,
        cv2.IMWRITE_JPEG_PROGRESSIVE,
        int(progressive),
    )
    for marker, payload in segments:
        segment = bytes([0xFF, marker]) + struct.pack(">H", len(payload) + 2) + payload
        data = data[:2] + segment + data[2:]
    height, width = image.shape[:2]
    assert codecs.image_size(data, "jpeg", "f") == (height, width)
    decoded = codecs.decode_image(data, "jpeg", MAX_PIXELS, "f")
    assert decoded.shape == image.shape and decoded.dtype == np.uint8
    if quality >= 95:  # lossy, but close at high quality on average
        assert np.abs(decoded.astype(int) - image.astype(int)).mean() < 40


@FAST
@given(height=st.integers(1, 2**31 - 1), width=st.integers(1, 2**31 - 1))
def test_codecs_png_header_size_is_checked_before_decoding(height: int, width: int):
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    header = codecs.PNG_SIGNATURE + struct.pack(">I", 13) + chunk
    data = header + struct.pack(">I", zlib.crc32(chunk))  # no pixel data at all
    assert codecs.image_size(data, "png", "f") == (height, width)
    limit = 64 * 64
    expected = PayloadTooLargeError if height * width > limit else InvalidInputError
    with pytest.raises(expected):  # too large, or (small) no pixels to decode
        codecs.decode_image(data, "png", limit, "f")


@FAST
@given(height=st.integers(0, 65535), width=st.integers(0, 65535))
def test_codecs_jpeg_header_size_is_checked_before_decoding(height: int, width: int):
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, height, width, 1) + b"\x01\x11\x00"
    data = b"\xff\xd8" + sof + b"\xff\xd9"
    assert codecs.image_size(data, "jpeg", "f") == (height, width)
    with pytest.raises(INPUT_ERRORS):
        codecs.decode_image(data, "jpeg", 64 * 64, "f")


# --------------------------------------------------------------------------- arbitrary input

values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**64), 2**64)
    | st.floats()
    | st.text(max_size=30)
    | st.binary(max_size=40),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner),
    max_leaves=12,
)
png_like = st.binary(max_size=200).map(lambda tail: codecs.PNG_SIGNATURE + tail)
png_headed = st.tuples(st.integers(0, 300), st.integers(0, 300), st.binary(max_size=300)).map(
    lambda t: codecs.PNG_SIGNATURE + b"\x00\x00\x00\x0dIHDR" + struct.pack(">II", t[1], t[0]) + t[2]
)
jpeg_headed = st.tuples(st.integers(0, 300), st.integers(0, 300), st.binary(max_size=300)).map(
    lambda t: b"\xff\xd8\xff\xc0\x00\x11\x08" + struct.pack(">HH", t[0], t[1]) + t[2]
)
image_bytes = st.binary(max_size=200) | png_like | png_headed | jpeg_headed
shape_values = st.lists(
    st.integers(-3, 70) | st.sampled_from([2**31, 2**63 - 1, 2**64]), max_size=5
)
frame_values = (
    values
    | image_bytes
    | image_bytes.map(lambda b: base64.b64encode(b).decode())
    | st.text(alphabet="ABCDEFGHabcdefgh0123456789+/=", max_size=40)
)
frame_dicts = st.dictionaries(
    st.sampled_from(["png", "jpeg", "raw", "shape", "other"]),
    frame_values | shape_values | st.binary(max_size=300).map(bytearray),
    max_size=4,
)
OVERFLOW_N = (2**64 + 2) // 3  # N·1·1·3 wraps around to 2 in int64 arithmetic


@settings(
    max_examples=400,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(frame=frame_dicts, max_pixels=st.sampled_from([1, 100, MAX_PIXELS]))
@example(frame={"raw": b"ab", "shape": [OVERFLOW_N, 1, 1, 3]}, max_pixels=MAX_PIXELS)
@example(
    frame={"raw": base64.b64encode(b"ab").decode(), "shape": [OVERFLOW_N, 1, 1, 3]}, max_pixels=1
)
@example(frame={"raw": bytes(6), "shape": [2, 1, 1, 3]}, max_pixels=MAX_PIXELS)
@example(frame={"png": b"\x89PNG\r\n\x1a\n" + bytes(40)}, max_pixels=MAX_PIXELS)
def test_codecs_decode_frame_only_raises_input_errors(frame: dict[str, Any], max_pixels: int):
    try:
        decoded = codecs.decode_frame(frame, max_pixels, "frames[0]")
    except INPUT_ERRORS:
        return
    assert decoded.dtype == np.uint8 and decoded.ndim == 3 and decoded.shape[2] == 3
    assert decoded.shape[0] * decoded.shape[1] <= max_pixels


@settings(max_examples=300, deadline=None, database=None, derandomize=True)
@given(
    frames=values
    | st.lists(frame_dicts, max_size=3)
    | st.fixed_dictionaries({"data": st.binary(max_size=200) | values, "shape": shape_values}),
    max_frames=st.integers(1, 4),
)
@example(frames={"data": b"ab", "shape": [OVERFLOW_N, 1, 1, 3]}, max_frames=4)
def test_codecs_decode_frames_only_raises_input_errors(frames: Any, max_frames: int):
    try:
        decoded = codecs.decode_frames(frames, MAX_PIXELS, max_frames)
    except INPUT_ERRORS:
        return
    assert 1 <= len(decoded) <= max_frames


def _packb(value: Any) -> bytes:
    try:
        return msgpack.packb(value, use_bin_type=True)
    except OverflowError:  # an integer msgpack cannot carry (beyond 64 bits)
        return msgpack.packb(str(value), use_bin_type=True)


@settings(max_examples=300, deadline=None, database=None, derandomize=True)
@given(body=st.binary(max_size=300) | values.map(_packb))
def test_codecs_unpack_msgpack_only_raises_input_errors(body: bytes):
    try:
        value = codecs.unpack_msgpack(body)
    except InvalidInputError:
        return
    assert isinstance(value, dict)


def _objects(value: Any) -> int:
    """Objects msgpack encodes for ``value``: itself, plus every key and item inside it."""
    if isinstance(value, dict):
        return 1 + sum(_objects(k) + _objects(v) for k, v in value.items())
    if isinstance(value, list | tuple):
        return 1 + sum(_objects(v) for v in value)
    return 1


@FAST
@given(value=st.dictionaries(st.text(max_size=8), values, max_size=6))
def test_codecs_msgpack_scan_counts_every_object(value: dict[str, Any]):
    """The header walk counts exactly the objects msgpack builds: a body of that many passes
    (and unpacks), one fewer allowed is a 413 before anything is built."""
    body = _packb(value)
    if not body or (body[0] not in range(0x80, 0x90) and body[0] not in (0xDE, 0xDF)):
        return  # _packb fell back to a string
    count = _objects(value)
    limits = codecs.MsgpackLimits(max_objects=count, max_array_len=2**31, max_map_len=2**31)
    assert _packb(codecs.unpack_msgpack(body, limits)) == body  # (NaN != NaN: compare bytes)
    with pytest.raises(PayloadTooLargeError, match="objects"):
        scan_msgpack(body, count - 1)


# --------------------------------------------------------------------------- result blocks


@FAST
@given(
    array=arrays(
        st.sampled_from([np.float16, np.float32, np.float64, ">f4", np.int32, np.uint8]),
        array_shapes(min_dims=0, max_dims=4, max_side=6),
    ),
    transpose=st.booleans(),
)
def test_codecs_float32_block_round_trips(array: np.ndarray, transpose: bool):
    if transpose:
        array = array.T  # non-contiguous input
    with np.errstate(over="ignore", invalid="ignore"):
        expected = array.astype(np.float32)
        block = codecs.float32_block(array)
    assert len(block) == 4 * array.size
    back = np.frombuffer(block, dtype="<f4").reshape(array.shape)
    np.testing.assert_array_equal(back, expected)  # NaN == NaN here


# --------------------------------------------------------------------------- client ↔ server


@st.composite
def frame_batches(draw: st.DrawFn) -> np.ndarray:
    count, height, width = draw(st.integers(1, 4)), draw(sides), draw(sides)
    batch = draw(arrays(np.uint8, (count, height, width, 3)))
    if draw(st.booleans()):  # a strided view, as a vectorised env may hand over
        batch = np.ascontiguousarray(np.repeat(batch, 2, axis=2))[:, :, ::2]
    return batch


tasks = st.sampled_from(
    [
        (None, None, "cow", None),
        ("hunt a cow", None, None, None),
        (None, None, None, ["cow", "pig"]),
        (None, ["hunt a cow", "shear a sheep"], None, None),
    ]
)
client_options = st.fixed_dictionaries(
    {},
    optional={
        "kernel": st.sampled_from(["gaussian", "linear", "none"]),
        "return_maps": st.booleans(),
        "binarize": st.none() | st.floats(0, 0.99),
    },
)


@FAST
@given(
    frames=frame_batches(),
    task=tasks,
    options=client_options,
    fmt=st.sampled_from(["msgpack", "json"]),
)
def test_codecs_client_requests_decode_to_the_same_frames(frames, task, options, fmt):
    """``reward_client._wire`` encodes; the server's codecs and schemas decode the same frames,
    task and options (msgpack: one contiguous block; JSON: base64 raw frames)."""
    batch = _wire.as_frames(frames)
    body, headers = _wire.encode_rewards_request(batch, _wire.task_fields(*task), options, fmt)
    if fmt == "msgpack":
        assert headers["Content-Type"] == codecs.MEDIA_MSGPACK
        payload = codecs.unpack_msgpack(body)
        raw_frames = payload.pop("frames")
        parsed = RewardsTask.model_validate(payload)
    else:
        parsed = RewardsRequest.model_validate_json(body)
        raw_frames = [frame.model_dump() for frame in parsed.frames]
    decoded = codecs.decode_frames(raw_frames, MAX_PIXELS, max_frames=len(batch))
    np.testing.assert_array_equal(np.stack(list(decoded)), frames)
    chosen = {
        k: v
        for k, v in zip(("instruction", "instructions", "target", "targets"), task, strict=True)
        if v
    }
    assert {k: getattr(parsed, k) for k in chosen} == chosen
    assert parsed.options.model_dump(include=set(options)) == options


@dataclass(frozen=True)
class _Info:
    name: str = "mineclip-tiny"
    fingerprint: str = "synthetic:0/mineclip-tiny"
    weights: str = "synthetic"
    synthetic: bool = True


@FAST
@given(
    count=st.integers(1, 5),
    data=st.data(),
    return_maps=st.booleans(),
    with_embeddings=st.booleans(),
)
def test_codecs_server_msgpack_results_decode_in_the_client(
    count, data, return_maps, with_embeddings
):
    floats = st.floats(-1e6, 1e6, width=32)
    rewards = data.draw(arrays(np.float32, (count,), elements=floats))
    maps = data.draw(arrays(np.float32, (count, 10, 16), elements=floats))
    embeddings = (
        data.draw(arrays(np.float32, (count, 8), elements=floats)) if with_embeddings else None
    )
    targets = data.draw(st.lists(st.text(max_size=10), min_size=count, max_size=count))
    result = RewardResult(rewards, maps, targets, embeddings, synthetic=True)
    payload = rewards_payload(result, return_maps, _Info(), {"total": 1.5}, [], MSGPACK)
    decoded = _wire.decode_rewards_response(codecs.pack_msgpack(payload), codecs.MEDIA_MSGPACK)
    np.testing.assert_array_equal(decoded.rewards, rewards)
    if return_maps:
        np.testing.assert_array_equal(decoded.maps, maps)
    else:
        assert decoded.maps is None
    if with_embeddings:
        np.testing.assert_array_equal(decoded.embeddings, embeddings)
    else:
        assert decoded.embeddings is None
    assert decoded.targets == targets and decoded.synthetic and decoded.timings_ms == {"total": 1.5}


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
    max_leaves=20,
)


@FAST
@given(payload=st.dictionaries(st.text(), json_values, max_size=6))
def test_codecs_dump_json_sends_what_json_response_would(payload: dict[str, Any]):
    """The answer dumped item by item (so a thread building it yields the GIL) is byte for
    byte Starlette's one-call ``JSONResponse`` rendering."""
    from starlette.responses import JSONResponse

    assert codecs.dump_json(payload) == JSONResponse(payload).body
