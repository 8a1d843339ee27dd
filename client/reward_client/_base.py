"""What every client shares: retries, request planning, what the server said about itself.

* :class:`Attempts` — one call's tries under a :class:`RetryPolicy` (backoff, ``Retry-After``,
  the give-up error), driven by the sync and async HTTP clients and the Ray handle client alike.
* :class:`ClientCore` — the transport-neutral core: ``/v1/model``'s grid, input size and limits,
  frames downsized to the model input and split into requests within the limits, the synthetic
  warning. :mod:`.ray`'s ``RayRewardClient`` is built on it.
* :class:`BaseClient` — the HTTP configuration on top (URLs, encoding, headers, status checks).

The twins (:mod:`._client`) and the Ray client only differ in how they send and sleep;
everything that decides *what* to send and *whether* to retry lives here, once.
"""

from __future__ import annotations

import logging
import random
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import httpx
import numpy as np

from ._batches import (
    READ_MODEL,
    Chunk,
    Encoder,
    FramesCall,
    PreparedFrames,
    R,
    Step,
    Steps,
    frames_per_request,
)
from ._errors import (
    BadRequestError,
    PayloadTooLargeError,
    RewardClientError,
    UnavailableError,
    error_from_response,
)
from ._resize import aspect_changed
from ._resize import downsize_frames as downsized
from ._server import RequestLimits, ServerInfo
from ._transport import Answer
from ._wire import (
    EmbeddingsResult,
    ModelSummary,
    RewardResult,
    as_frames,
    decode_embeddings_response,
    decode_mineclip_response,
    decode_rewards_response,
    encode_embeddings_request,
    encode_mineclip_request,
    encode_rewards_request,
    task_fields,
)

log = logging.getLogger("reward_client")

DEFAULT_TIMEOUT = httpx.Timeout(60.0, connect=5.0)
MAX_WARNINGS_LOGGED = 32
"""Distinct frame warnings one client logs (each once); later ones are only in the results."""
PER_FRAME_TASKS = ("instructions", "targets")
ResultT = TypeVar("ResultT", RewardResult, EmbeddingsResult)
OPTION_NAMES = frozenset(
    {
        "kernel",
        "argmax_mask",
        "binarize",
        "denoise",
        "vocabulary",
        "extra_words",
        "return_maps",
        "return_embeddings",
        "top_words",
    }
)


@dataclass(frozen=True)
class RetryPolicy:
    """Bounded retries with exponential backoff and jitter.

    Connection errors, timeouts and 503 (overloaded / not ready / draining) are retried, the
    server's ``Retry-After`` is honoured (capped at ``max_backoff_s``); 4xx and other 5xx are not.

    Attributes:
        max_attempts: total tries per call (1 = no retry).
        backoff_s: first delay; doubles each retry.
        max_backoff_s: cap of any single delay.
        jitter: each delay is multiplied by a random factor in [1 − jitter, 1 + jitter].
    """

    max_attempts: int = 6
    backoff_s: float = 0.2
    max_backoff_s: float = 5.0
    jitter: float = 0.25

    def delay(self, attempt: int, retry_after_s: float | None = None) -> float:
        base = min(self.max_backoff_s, self.backoff_s * 2**attempt)
        if retry_after_s is not None:
            base = min(self.max_backoff_s, max(base, retry_after_s))
        return base * random.uniform(1.0 - self.jitter, 1.0 + self.jitter)


# The implicit ``/v1/model`` read before a call's first frames: one attempt, so an unreachable
# service costs the call's own retry budget only once.
INFO_PROBE = RetryPolicy(max_attempts=1)


class Attempts:
    """One call's tries under a :class:`RetryPolicy`, for every client's retry loop.

    The clients differ only in how they send and sleep; how many tries, how long to wait
    (backoff, the server's ``Retry-After``) and the error once they are spent are decided here::

        attempts = Attempts(policy, "/v1/rewards")
        for attempt in attempts:
            ...                                  # send; return the answer if it is one
            pause = attempts.failed(attempt, error, retry_after)
            if pause is not None:
                time.sleep(pause)                # or ``await asyncio.sleep(pause)``
        raise attempts.give_up()
    """

    def __init__(self, policy: RetryPolicy, what: str) -> None:
        self.policy = policy
        self.what = what
        self.error: RewardClientError | None = None

    def __iter__(self) -> Iterator[int]:
        return iter(range(self.policy.max_attempts))

    def failed(
        self, attempt: int, error: RewardClientError | None, retry_after_s: float | None = None
    ) -> float | None:
        """Try ``attempt`` failed in a way worth retrying: the pause before the next try, or
        ``None`` after the last one."""
        self.error = error
        if attempt + 1 >= self.policy.max_attempts:
            return None
        return self.policy.delay(attempt, retry_after_s)

    def give_up(self) -> UnavailableError:
        """The error of a call whose tries are spent (the last failure's code)."""
        error = self.error
        message = f"{self.what} failed after {self.policy.max_attempts} attempts: "
        return UnavailableError(
            message + (error.message if error else "?"),
            code=error.code if error else "unavailable",
        )


def _retry_after(response: Answer) -> float | None:
    value = response.headers.get("retry-after")
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None


def rewards_task(
    instruction: str | None,
    instructions: Sequence[str] | None,
    target: str | None,
    targets: Sequence[str] | None,
    options: dict[str, Any],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(task fields, options) of a rewards call, checked; shared by the HTTP and Ray clients."""
    unknown = set(options) - OPTION_NAMES
    if unknown:
        raise TypeError(f"unknown reward options: {sorted(unknown)}")
    for name, value in (("instructions", instructions), ("targets", targets)):
        if isinstance(value, str):  # list("pig") would silently be ["p", "i", "g"]
            raise TypeError(f"{name} takes one string per frame; use {name[:-1]}= for one")
    task = task_fields(
        instruction,
        list(instructions) if instructions is not None else None,
        target,
        list(targets) if targets is not None else None,
    )
    clean = {k: list(v) if isinstance(v, tuple) else v for k, v in options.items()}
    return task, clean


def split_task(task: dict[str, Any]) -> tuple[dict[str, list[Any]], dict[str, Any]]:
    """(fields with one value per frame, sliced with the frames; fields for the whole call)."""
    per_frame = {k: v for k, v in task.items() if k in PER_FRAME_TASKS}
    shared = {k: v for k, v in task.items() if k not in PER_FRAME_TASKS}
    return per_frame, shared


class ClientCore:
    """What a client knows and decides whatever carries its requests (HTTP or a Ray handle).

    ``/v1/model``'s grid, input size and limits, read once before the first frames; frames
    downsized to the model input; a call split into requests within the limits (and halved when
    the service still refuses one as too large); the synthetic-weights warning; the count of
    requests sent. A subclass says how one request goes out (``send`` in :meth:`_send_frames`)
    and how the model is read (``model(retry=...)``).
    """

    def __init__(self, *, retry: RetryPolicy | None, downsize_frames: bool) -> None:
        self.retry = retry or RetryPolicy()
        self.downsize_frames = downsize_frames
        self.requests_sent = 0
        self._warned_synthetic = False
        self._warned: set[str] = set()  # frame warnings already logged (server's and own)
        self._server_info: ServerInfo | None = None
        self._info_refused = False  # /v1/model answered 4xx: an old or foreign server
        self._info_wanted = True  # False after a failed read, until the service answers again
        self._warned_split = False

    def _where(self) -> str:
        """The service, as log lines and errors name it."""
        raise NotImplementedError

    def _json_body(self) -> bool:
        """Whether frames travel base64-encoded (a third larger) in the request body."""
        return False

    def _probe_model(self) -> None:
        """Read ``/v1/model`` once, with a single attempt (the sync clients' ``model``)."""
        raise NotImplementedError

    # --- what the server said about itself ----------------------------------------------------

    def _remember_model(self, model: Any) -> dict[str, Any]:
        """Keep ``/v1/model``'s grid, input size and limits for shaping later calls."""
        try:
            self._server_info = ServerInfo.from_json(model)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f"/v1/model does not describe a model: {exc!r}") from exc
        return model

    def _needs_info(self) -> bool:
        return self._server_info is None and not self._info_refused and self._info_wanted

    def _on_info_error(self, error: Exception) -> None:
        """A failed read of ``/v1/model``: the call goes on without it (frames as they are).

        A 4xx or an answer without a grid means this server will never say: stop asking. An
        unreachable one is asked again after it next answers a call, not before every call of
        an outage (each would cost an extra connection attempt).
        """
        if isinstance(error, BadRequestError | ValueError):
            self._info_refused = True
        else:
            self._info_wanted = False
        message = error.message if isinstance(error, RewardClientError) else repr(error)
        log.info("reward service %s: no /v1/model (%s)", self._where(), message)

    def _answered(self) -> None:
        """A frames request was answered: ask ``/v1/model`` again if reading it failed."""
        self._info_wanted = True

    def _on_split(self, count: int, error: PayloadTooLargeError) -> None:
        if not self._warned_split:  # once per client: the service's limits do not change
            self._warned_split = True
            log.warning(
                "a request of %d frames is over the service's limits (%s): splitting it; "
                "every call this large will be",
                count,
                error.message,
            )

    def _known_info(self) -> ServerInfo:
        if self._server_info is None:
            raise RewardClientError(
                f"{self._where()}/v1/model does not describe the model (no grid)",
                code="no_model_info",
            )
        return self._server_info

    def _limits(self) -> RequestLimits:
        return self._server_info.limits if self._server_info is not None else RequestLimits()

    # --- planning a call's requests -----------------------------------------------------------

    def _frames_call(
        self,
        frames: Any,
        per_frame: dict[str, list[Any]],
        encode: Encoder | None,
        *,
        fixed_bytes: int = 0,
        per_frame_bytes: int = 0,
    ) -> PreparedFrames:
        """A call's checked frames and fields; planned into requests once the limits are known."""
        array = as_frames(frames)
        for name, values in per_frame.items():
            if len(values) != len(array):
                raise ValueError(f"got {len(values)} {name} for {len(array)} frames")
        return PreparedFrames(array, per_frame, encode, fixed_bytes, per_frame_bytes)

    def _plan(self, prepared: PreparedFrames) -> FramesCall[Any]:
        """Downsize the frames to the model input and plan requests within the limits."""
        array, info, resized = prepared.frames, self._server_info, False
        if self.downsize_frames and info is not None and info.input_size is not None:
            fitted = downsized(array, info.input_size)
            resized, array = fitted is not array, fitted
            if resized and aspect_changed(prepared.frames.shape[1:3], info.input_size):
                height, width = prepared.frames.shape[1:3]
                self._warn_once(
                    f"frames of {height}×{width} are stretched to the model's "
                    f"{info.input_size[0]}×{info.input_size[1]} (another aspect ratio): objects "
                    "are distorted; crop or pad frames to the model's aspect ratio first"
                )
        limits = self._limits()
        chunk_size = frames_per_request(
            (array.shape[1], array.shape[2], array.shape[3]),
            limits,
            json_body=self._json_body(),
            fixed_bytes=prepared.fixed_bytes,
            per_frame_bytes=prepared.per_frame_bytes,
        )
        hint = self._too_large_hint(resized)
        return FramesCall(
            array, prepared.per_frame, prepared.encode, limits, chunk_size, hint, self._on_split
        )

    def _too_large_hint(self, resized: bool) -> str:
        info = self._server_info
        size = info.input_size if info is not None else None
        model = f"{size[0]}×{size[1]}" if size else "its model input size"
        if resized:
            return (
                f"even downsized to the model input ({model}) the frame is refused: raise the "
                "service's limits (limits.max_body_bytes, limits.max_image_pixels)"
            )
        fix = (
            "create the client with downsize_frames=True (the default) so it downsizes frames "
            "to the model input"
            if not self.downsize_frames
            else "send smaller frames"
        )
        return (
            f"{fix} ({model}: the service resizes every frame to it anyway), or raise the "
            "service's limits (limits.max_body_bytes, limits.max_image_pixels)"
        )

    def _exchange(
        self, prepared: PreparedFrames, parse: Callable[[Any], R]
    ) -> Generator[Step, Any, list[R]]:
        """A frames call as the steps its client performs, the same for every client.

        Yields what to do next — :data:`READ_MODEL` (read ``/v1/model`` with one attempt) or
        a :class:`~._batches.Chunk` to send with retries — and is sent the answer, or thrown
        the error. Returns the parsed results in frame order. Every decision lives here: when
        to read the model, how the call is planned, that a chunk refused as too large is split
        and sent again; the clients only perform the steps, with or without ``await``
        (:meth:`_send_chunks`, ``AsyncRewardClient._send_frames``).
        """
        if self._needs_info():
            try:
                yield READ_MODEL
            except (RewardClientError, ValueError) as exc:
                self._on_info_error(exc)
        call: FramesCall[R] = self._plan(prepared)
        while (chunk := call.next()) is not None:
            try:
                answer = yield chunk
            except PayloadTooLargeError as exc:
                call.too_large(chunk, exc)
                continue
            self._answered()
            call.answered(parse(answer))
        return call.results

    def _send_chunks(
        self,
        prepared: PreparedFrames,
        send: Callable[[Chunk, RetryPolicy | None], Any],
        parse: Callable[[Any], R],
        retry: RetryPolicy | None,
    ) -> list[R]:
        """A frames call for the sync clients: :meth:`_exchange`'s steps performed with
        ``send(chunk, retry)`` (one request, with retries) and :meth:`_probe_model`."""
        steps = Steps(self._exchange(prepared, parse))
        while (step := steps.next()) is not None:
            try:
                if isinstance(step, Chunk):
                    steps.answer(send(step, retry))
                else:
                    self._probe_model()  # kept by the client: the exchange needs no answer
            except Exception as exc:  # the exchange decides which errors it handles
                steps.fail(exc)
        return steps.results

    def _warn_once(self, message: str) -> None:
        """Log a warning about the frames once per distinct message per client (at most
        :data:`MAX_WARNINGS_LOGGED` messages: a long run is told, not flooded)."""
        if message in self._warned or len(self._warned) >= MAX_WARNINGS_LOGGED:
            return
        self._warned.add(message)
        log.warning("reward service %s: %s", self._where(), message)

    def _noted(self, result: ResultT) -> ResultT:
        """``result``, its synthetic weights and frame warnings logged (once each): what every
        transport does with an answer."""
        self._warn_synthetic(result.model)
        for message in result.warnings:
            self._warn_once(message)
        return result

    def _warn_synthetic(self, model: ModelSummary) -> None:
        if model.synthetic and not self._warned_synthetic:
            self._warned_synthetic = True  # once per client: a run can't miss it, nor drown in it
            log.warning(
                "reward service %s runs SYNTHETIC (untrained) weights %s: its rewards are "
                "meaningless noise",
                self._where(),
                model.fingerprint,
            )


class BaseClient(ClientCore):
    """The HTTP clients' configuration and the pure parts of every HTTP call."""

    def __init__(
        self,
        base_url: str | Sequence[str] = "http://127.0.0.1:8000",
        *,
        encoding: str = "msgpack",
        timeout: httpx.Timeout | float = DEFAULT_TIMEOUT,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
        uds: str | None = None,
        downsize_frames: bool = True,
    ) -> None:
        urls = [base_url] if isinstance(base_url, str) else list(base_url)
        if not urls:
            raise ValueError("at least one base_url is needed")
        if encoding not in ("msgpack", "json"):
            raise ValueError("encoding must be 'msgpack' or 'json'")
        super().__init__(retry=retry, downsize_frames=downsize_frames)
        self.base_urls = [url.rstrip("/") for url in urls]
        self.encoding = encoding
        self.timeout = timeout if isinstance(timeout, httpx.Timeout) else httpx.Timeout(timeout)
        self.uds = uds
        self._headers = {"User-Agent": "reward-client/0.1"}
        if api_key:
            self._headers["Authorization"] = f"Bearer {api_key}"
        self._api_key = api_key
        self._next_url = 0

    def config(self) -> dict[str, Any]:
        """The constructor's arguments, to build an equal client: ``type(c)(**c.config())``.

        Wrappers record this (not the client object, which holds sockets) so Gymnasium can
        re-create them from their spec. A custom ``transport=`` is not part of it. The API key
        is, so do not log a wrapper's spec when one is set.
        """
        return {
            "base_url": list(self.base_urls),
            "encoding": self.encoding,
            "timeout": self.timeout,
            "retry": self.retry,
            "api_key": self._api_key,
            "uds": self.uds,
            "downsize_frames": self.downsize_frames,
        }

    def _where(self) -> str:
        return self.base_urls[0]

    def _json_body(self) -> bool:
        return self.encoding == "json"

    # --- URL rotation and retry decisions ------------------------------------------------

    def _url_for(self, attempt: int) -> str:
        """Round-robin across base URLs per call; each retry moves on to the next one."""
        if attempt == 0:
            self._next_url = (self._next_url + 1) % len(self.base_urls)
        return self.base_urls[(self._next_url + attempt) % len(self.base_urls)]

    def _on_transport_error(self, exc: httpx.TransportError, url: str) -> RewardClientError:
        # INFO, not WARNING: a caller that degrades during an outage warns once itself, and one
        # that does not gets the final UnavailableError; a warning per attempt drowns both.
        log.info("reward service %s unreachable: %s", url, exc)
        return UnavailableError(f"cannot reach {url}: {exc}", code="unreachable")

    def _check(
        self, response: Answer
    ) -> tuple[Answer | None, RewardClientError | None, float | None]:
        """(response to return, error to retry with, retry-after); raises on non-retryable."""
        if response.status_code < 400:
            return response, None, None
        try:
            body = response.json()
        except ValueError:
            body = None
        error = error_from_response(response.status_code, body)
        if response.status_code == 503:
            return None, error, _retry_after(response)
        raise error

    # --- request builders and parsers ---------------------------------------------------------

    def _rewards_call(
        self,
        frames: Any,
        instruction: str | None,
        instructions: Sequence[str] | None,
        target: str | None,
        targets: Sequence[str] | None,
        options: dict[str, Any],
    ) -> PreparedFrames:
        task, clean = rewards_task(instruction, instructions, target, targets, options)
        per_frame, shared = split_task(task)
        encoding = self.encoding

        def encode(chunk: np.ndarray, fields: dict[str, Any]) -> tuple[bytes, dict[str, str]]:
            return encode_rewards_request(chunk, {**shared, **fields}, clean, encoding)

        texts = [str(v) for values in per_frame.values() for v in values]
        return self._frames_call(
            frames,
            per_frame,
            encode,
            fixed_bytes=len(repr(clean)) + len(repr(shared)),
            per_frame_bytes=max(map(len, texts), default=0) + 8,
        )

    def _embeddings_call(self, frames: Any) -> PreparedFrames:
        encoding = self.encoding

        def encode(chunk: np.ndarray, _fields: dict[str, Any]) -> tuple[bytes, dict[str, str]]:
            return encode_embeddings_request(chunk, encoding)

        return self._frames_call(frames, {}, encode)

    def _rewards_result(self, response: Answer) -> RewardResult:
        content_type = response.headers.get("content-type", "")
        return self._noted(decode_rewards_response(response.content, content_type))

    def _embeddings_result(self, response: Answer) -> EmbeddingsResult:
        content_type = response.headers.get("content-type", "")
        return self._noted(decode_embeddings_response(response.content, content_type))

    @staticmethod
    def _mineclip_call(
        embeddings: Any, prompt: str, negative_prompts: Sequence[str] | None
    ) -> tuple[bytes, dict[str, str]]:
        negatives = list(negative_prompts) if negative_prompts is not None else None
        return encode_mineclip_request(np.asarray(embeddings), prompt, negatives)

    @staticmethod
    def _mineclip_result(response: Answer) -> np.ndarray:
        return decode_mineclip_response(response.content, response.headers.get("content-type", ""))
