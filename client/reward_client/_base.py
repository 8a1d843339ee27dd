"""What the sync and async clients share: URLs, retries, request building, response parsing.

The twins (:mod:`._client`) only differ in how they send and sleep; everything that decides
*what* to send and *whether* to retry lives here, once.
"""

from __future__ import annotations

import logging
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np

from ._errors import RewardClientError, UnavailableError, error_from_response
from ._wire import (
    RewardResult,
    as_frames,
    decode_mineclip_response,
    decode_rewards_response,
    encode_mineclip_request,
    encode_rewards_request,
    task_fields,
)

log = logging.getLogger("reward_client")

DEFAULT_TIMEOUT = httpx.Timeout(60.0, connect=5.0)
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


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("retry-after")
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None


class BaseClient:
    """Configuration and the pure parts of every call."""

    def __init__(
        self,
        base_url: str | Sequence[str] = "http://127.0.0.1:8000",
        *,
        encoding: str = "msgpack",
        timeout: httpx.Timeout | float = DEFAULT_TIMEOUT,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
        uds: str | None = None,
    ) -> None:
        urls = [base_url] if isinstance(base_url, str) else list(base_url)
        if not urls:
            raise ValueError("at least one base_url is needed")
        if encoding not in ("msgpack", "json"):
            raise ValueError("encoding must be 'msgpack' or 'json'")
        self.base_urls = [url.rstrip("/") for url in urls]
        self.encoding = encoding
        self.timeout = timeout if isinstance(timeout, httpx.Timeout) else httpx.Timeout(timeout)
        self.retry = retry or RetryPolicy()
        self.uds = uds
        self._headers = {"User-Agent": "reward-client/0.1"}
        if api_key:
            self._headers["Authorization"] = f"Bearer {api_key}"
        self._api_key = api_key
        self._next_url = 0
        self.requests_sent = 0
        self._warned_synthetic = False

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
        }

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
        self, response: httpx.Response
    ) -> tuple[httpx.Response | None, RewardClientError | None, float | None]:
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

    def _give_up(
        self, error: RewardClientError | None, path: str, attempts: int
    ) -> RewardClientError:
        message = f"{path} failed after {attempts} attempts: {error.message if error else '?'}"
        return UnavailableError(message, code=error.code if error else "unavailable")

    # --- request builders and parsers ---------------------------------------------------------

    def _rewards_call(
        self,
        frames: Any,
        instruction: str | None,
        instructions: Sequence[str] | None,
        target: str | None,
        targets: Sequence[str] | None,
        options: dict[str, Any],
    ) -> tuple[bytes, dict[str, str]]:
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
        return encode_rewards_request(as_frames(frames), task, clean, self.encoding)

    def _rewards_result(self, response: httpx.Response) -> RewardResult:
        result = decode_rewards_response(response.content, response.headers.get("content-type", ""))
        if result.synthetic and not self._warned_synthetic:
            self._warned_synthetic = True  # once per client: a run can't miss it, nor drown in it
            log.warning(
                "reward service %s runs SYNTHETIC (untrained) weights %s: its rewards are "
                "meaningless noise",
                self.base_urls[0],
                result.model.fingerprint,
            )
        return result

    @staticmethod
    def _mineclip_call(
        embeddings: Any, prompt: str, negative_prompts: Sequence[str] | None
    ) -> tuple[bytes, dict[str, str]]:
        negatives = list(negative_prompts) if negative_prompts is not None else None
        return encode_mineclip_request(np.asarray(embeddings), prompt, negatives)

    @staticmethod
    def _mineclip_result(response: httpx.Response) -> np.ndarray:
        return decode_mineclip_response(response.content, response.headers.get("content-type", ""))
