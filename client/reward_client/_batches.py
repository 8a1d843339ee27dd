"""One call over N frames as the requests that fit the service's limits.

A call's frames are downsized to the model input first (see :mod:`._resize`; the service would
resize them to it anyway), then split into consecutive chunks that respect the limits
``/v1/model`` advertises: frames per request, pixels per request, body bytes. Results do not
depend on how frames are batched, so the chunks' results are joined in frame order. A request
the service still refuses as too large (limits not advertised, or changed) is split in halves;
a single frame over the limits raises :class:`~._errors.PayloadTooLargeError` saying what to do.

The sync and async HTTP clients and the Ray handle client drive the same :class:`FramesCall`,
through the same steps (:class:`Steps`); only their sending differs (a handle call takes the
chunk's arrays as they are: no body; the async client awaits).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from ._errors import PayloadTooLargeError
from ._server import RequestLimits

R = TypeVar("R")
Encoder = Callable[[np.ndarray, dict[str, Any]], tuple[bytes, dict[str, str]]]

# Bytes a request holds besides its frames' pixels (task, options, keys), per request and per
# frame; the encoded body is measured before sending, so these only need to be close.
BODY_OVERHEAD_BYTES = 1024
FRAME_OVERHEAD_BYTES = 96


@dataclass(frozen=True)
class PreparedFrames:
    """A call's checked frames (uint8 [N, H, W, 3]) and fields, before downsizing and planning.

    ``encode`` builds an HTTP body; ``None`` where the chunk's arrays are sent as they are (a
    Ray handle call). ``fixed_bytes`` / ``per_frame_bytes``: about how many bytes the request
    holds besides the pixels, for the whole request and per frame (its target, say).
    """

    frames: np.ndarray
    per_frame: dict[str, list[Any]]
    encode: Encoder | None
    fixed_bytes: int = 0
    per_frame_bytes: int = 0


@dataclass(frozen=True)
class Chunk:
    """Frames ``start:stop`` of a call as one request: the frames and their per-frame fields,
    and the encoded body (empty without an encoder)."""

    start: int
    stop: int
    body: bytes
    headers: dict[str, str]
    frames: np.ndarray
    fields: dict[str, list[Any]]

    @property
    def count(self) -> int:
        return self.stop - self.start


def frames_per_request(
    frame_shape: tuple[int, ...],
    limits: RequestLimits,
    *,
    json_body: bool,
    fixed_bytes: int,
    per_frame_bytes: int,
) -> int | None:
    """The most frames of ``frame_shape`` ([H, W, 3]) one request may hold, or ``None`` when
    the limits say nothing. At least 1: a frame over a limit goes alone, to be refused."""
    height, width, channels = frame_shape
    raw = height * width * channels
    encoded = (4 * -(-raw // 3) if json_body else raw) + FRAME_OVERHEAD_BYTES + per_frame_bytes
    bounds = [limits.max_frames_per_request]
    if limits.max_request_pixels is not None:
        bounds.append(limits.max_request_pixels // max(1, height * width))
    if limits.max_body_bytes is not None:
        bounds.append((limits.max_body_bytes - BODY_OVERHEAD_BYTES - fixed_bytes) // encoded)
    known = [bound for bound in bounds if bound is not None]
    return max(1, min(known)) if known else None


class FramesCall(Generic[R]):
    """The requests of one call over ``frames`` and their results, in frame order.

    Args:
        frames: uint8 [N, H, W, 3], already downsized.
        per_frame: request fields with one value per frame (``targets``, ``instructions``),
            sliced with the frames; everything else is in ``encode``.
        encode: (frames chunk, its per-frame fields) → (body, headers); ``None``: no body,
            the chunk's arrays are the request (its size is then the frames' bytes).
        limits: the service's advertised limits.
        chunk_size: frames per request from the limits (``None``: all in one).
        hint: what the caller can do when one frame is too large (ends the error message).
        on_split: told (frames, error) when the service refused a request of several frames.
    """

    def __init__(
        self,
        frames: np.ndarray,
        per_frame: dict[str, list[Any]],
        encode: Encoder | None,
        limits: RequestLimits,
        chunk_size: int | None,
        hint: str,
        on_split: Callable[[int, PayloadTooLargeError], None],
    ) -> None:
        self.frames, self.per_frame, self.encode = frames, per_frame, encode
        self.limits, self.hint, self.on_split = limits, hint, on_split
        count = len(frames)
        step = chunk_size or count or 1
        self.pending: deque[tuple[int, int]] = deque(
            (start, min(count, start + step)) for start in range(0, max(count, 1), step)
        )
        self.results: list[R] = []

    def next(self) -> Chunk | None:
        """The next request to send, or ``None`` when every frame has its result."""
        while self.pending:
            start, stop = self.pending.popleft()
            frames = self.frames[start:stop]
            fields = {k: v[start:stop] for k, v in self.per_frame.items()}
            body, headers = self.encode(frames, fields) if self.encode else (b"", {})
            size = len(body) if self.encode else frames.nbytes
            over = self._over_limits(stop - start, size)
            if over is not None and stop - start > 1:
                self._halve(start, stop)
                continue
            if over is not None:  # refused for sure: say so without sending it
                raise self._single_frame_error(over, size)
            return Chunk(start, stop, body, headers, frames, fields)
        return None

    def _over_limits(self, count: int, body_bytes: int) -> str | None:
        """Which advertised limit a request of ``count`` frames and this body breaks, if any."""
        limits, (height, width) = self.limits, self.frames.shape[1:3]
        if limits.max_body_bytes is not None and body_bytes > limits.max_body_bytes:
            return f"a body of {body_bytes} bytes; at most {limits.max_body_bytes} are allowed"
        if limits.max_image_pixels is not None and height * width > limits.max_image_pixels:
            return f"{height}×{width} pixels; at most {limits.max_image_pixels} are allowed"
        pixels = count * height * width
        if limits.max_request_pixels is not None and pixels > limits.max_request_pixels:
            return f"{pixels} pixels; at most {limits.max_request_pixels} per request"
        return None

    def answered(self, result: R) -> None:
        self.results.append(result)

    def too_large(self, chunk: Chunk, error: PayloadTooLargeError) -> None:
        """The service refused ``chunk`` with 413: split it, or raise for a single frame."""
        if chunk.count > 1:
            self.on_split(chunk.count, error)
            self._halve(chunk.start, chunk.stop)
            return
        size = len(chunk.body) if self.encode else chunk.frames.nbytes
        raise self._single_frame_error(error.message, size, error) from error

    def _single_frame_error(
        self, reason: str, body_bytes: int, refusal: PayloadTooLargeError | None = None
    ) -> PayloadTooLargeError:
        height, width = self.frames.shape[1:3]
        message = (
            f"{reason}; one {height}×{width} frame is over the service's limits "
            f"({body_bytes} bytes): {self.hint}"
        )
        if refusal is None:  # known from the advertised limits: nothing was sent (no status)
            details = {"reason": reason, "sent": False}
            return PayloadTooLargeError(message, code="payload_too_large", details=details)
        return PayloadTooLargeError(
            message,
            code=refusal.code,
            status=refusal.status,
            details=refusal.details,
            request_id=refusal.request_id,
        )

    def _halve(self, start: int, stop: int) -> None:
        middle = (start + stop) // 2
        self.pending.extendleft([(middle, stop), (start, middle)])


class ReadModel:
    """A step of a frames call (``ClientCore._exchange``): read ``/v1/model`` once, with one
    attempt, before planning the requests."""


READ_MODEL = ReadModel()
Step = Chunk | ReadModel


class Steps(Generic[R]):
    """Walks a client through a frames call (``ClientCore._exchange`` in :mod:`._base`):
    ``next()`` is the step to perform (``None`` once the call is done, its results in
    ``results``), then ``answer(value)`` or ``fail(error)`` says how it went. The loop around it
    is each client's only part::

        steps = Steps(self._exchange(prepared, parse))
        while (step := steps.next()) is not None:
            try:
                steps.answer(perform(step))      # or ``await perform(step)``
            except Exception as exc:
                steps.fail(exc)
        return steps.results
    """

    def __init__(self, exchange: Generator[Step, Any, list[R]]) -> None:
        self._exchange = exchange
        self._answer: Any = None
        self._error: Exception | None = None
        self.results: list[R] = []

    def next(self) -> Step | None:
        answer, error = self._answer, self._error
        self._answer, self._error = None, None
        try:
            return self._exchange.send(answer) if error is None else self._exchange.throw(error)
        except StopIteration as done:
            self.results = done.value
            return None

    def answer(self, value: Any) -> None:
        self._answer = value

    def fail(self, error: Exception) -> None:
        self._error = error
