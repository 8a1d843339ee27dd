"""The sync and async clients: thin twins over :class:`~._base.BaseClient`."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from typing import Any

import httpx
import numpy as np

from ._base import BaseClient, RetryPolicy
from ._errors import RewardClientError
from ._wire import RewardResult


class RewardClient(BaseClient):
    """Synchronous client with connection pooling, keep-alive, retries and failover.

    Example:
        >>> client = RewardClient("http://127.0.0.1:8000")             # doctest: +SKIP
        >>> result = client.rewards(frames, instruction="hunt a cow")  # doctest: +SKIP
        >>> result.rewards.shape, result.maps.shape                    # doctest: +SKIP
        ((4,), (4, 10, 16))
    """

    def __init__(self, *args: Any, transport: httpx.BaseTransport | None = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        if transport is None and self.uds:
            transport = httpx.HTTPTransport(uds=self.uds)
        self._http = httpx.Client(timeout=self.timeout, headers=self._headers, transport=transport)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> RewardClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _request(
        self,
        method: str,
        path: str,
        content: bytes | None = None,
        headers: dict | None = None,
        retry: RetryPolicy | None = None,
    ) -> httpx.Response:
        policy = retry or self.retry
        error: RewardClientError | None = None
        for attempt in range(policy.max_attempts):
            url = self._url_for(attempt)
            retry_after = None
            try:
                self.requests_sent += 1
                response = self._http.request(method, url + path, content=content, headers=headers)
                ok, error, retry_after = self._check(response)
                if ok is not None:
                    return ok
            except httpx.TransportError as exc:
                error = self._on_transport_error(exc, url)
            if attempt + 1 < policy.max_attempts:
                time.sleep(policy.delay(attempt, retry_after))
        raise self._give_up(error, path, policy.max_attempts)

    def rewards(
        self,
        frames: Any,
        *,
        instruction: str | None = None,
        instructions: Sequence[str] | None = None,
        target: str | None = None,
        targets: Sequence[str] | None = None,
        retry: RetryPolicy | None = None,
        **options: Any,
    ) -> RewardResult:
        """Focal rewards and maps for uint8 RGB frames [N, H, W, 3] (or one [H, W, 3] frame).

        ``retry`` overrides the client's policy for this call (a probe sends one attempt).
        """
        body, headers = self._rewards_call(
            frames, instruction, instructions, target, targets, options
        )
        response = self._request("POST", "/v1/rewards", body, headers, retry)
        return self._rewards_result(response)

    def targets(self, instruction: str) -> dict[str, Any]:
        """``{"target", "object_centric", "source"}`` for an instruction."""
        return self._request("POST", "/v1/targets", *_json({"instruction": instruction})).json()

    def mineclip_rewards(
        self, embeddings: Any, prompt: str, negative_prompts: Sequence[str] | None = None
    ) -> np.ndarray:
        """MineCLIP video reward of windows of CLS embeddings [B, T, 512] → float32 [B]."""
        body, headers = self._mineclip_call(embeddings, prompt, negative_prompts)
        return self._mineclip_result(self._request("POST", "/v1/mineclip-rewards", body, headers))

    def model(self) -> dict[str, Any]:
        """What the service has loaded (``synthetic`` true = untrained weights)."""
        return self._request("GET", "/v1/model").json()

    def health(self) -> bool:
        """True when the service is ready (``/readyz``), without retrying."""
        try:
            return self._http.get(self.base_urls[0] + "/readyz").status_code == 200
        except httpx.TransportError:
            return False


class AsyncRewardClient(BaseClient):
    """The asyncio twin of :class:`RewardClient` (same methods, awaitable)."""

    def __init__(
        self, *args: Any, transport: httpx.AsyncBaseTransport | None = None, **kwargs: Any
    ):
        super().__init__(*args, **kwargs)
        if transport is None and self.uds:
            transport = httpx.AsyncHTTPTransport(uds=self.uds)
        self._http = httpx.AsyncClient(
            timeout=self.timeout, headers=self._headers, transport=transport
        )

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncRewardClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def _request(
        self,
        method: str,
        path: str,
        content: bytes | None = None,
        headers: dict | None = None,
        retry: RetryPolicy | None = None,
    ) -> httpx.Response:
        policy = retry or self.retry
        error: RewardClientError | None = None
        for attempt in range(policy.max_attempts):
            url = self._url_for(attempt)
            retry_after = None
            try:
                self.requests_sent += 1
                response = await self._http.request(
                    method, url + path, content=content, headers=headers
                )
                ok, error, retry_after = self._check(response)
                if ok is not None:
                    return ok
            except httpx.TransportError as exc:
                error = self._on_transport_error(exc, url)
            if attempt + 1 < policy.max_attempts:
                await asyncio.sleep(policy.delay(attempt, retry_after))
        raise self._give_up(error, path, policy.max_attempts)

    async def rewards(
        self,
        frames: Any,
        *,
        instruction: str | None = None,
        instructions: Sequence[str] | None = None,
        target: str | None = None,
        targets: Sequence[str] | None = None,
        retry: RetryPolicy | None = None,
        **options: Any,
    ) -> RewardResult:
        body, headers = self._rewards_call(
            frames, instruction, instructions, target, targets, options
        )
        response = await self._request("POST", "/v1/rewards", body, headers, retry)
        return self._rewards_result(response)

    async def targets(self, instruction: str) -> dict[str, Any]:
        response = await self._request("POST", "/v1/targets", *_json({"instruction": instruction}))
        return response.json()

    async def mineclip_rewards(
        self, embeddings: Any, prompt: str, negative_prompts: Sequence[str] | None = None
    ) -> np.ndarray:
        body, headers = self._mineclip_call(embeddings, prompt, negative_prompts)
        response = await self._request("POST", "/v1/mineclip-rewards", body, headers)
        return self._mineclip_result(response)

    async def model(self) -> dict[str, Any]:
        return (await self._request("GET", "/v1/model")).json()

    async def health(self) -> bool:
        try:
            return (await self._http.get(self.base_urls[0] + "/readyz")).status_code == 200
        except httpx.TransportError:
            return False


def _json(payload: dict[str, Any]) -> tuple[bytes, dict[str, str]]:
    import json

    return json.dumps(payload).encode(), {"Content-Type": "application/json"}
