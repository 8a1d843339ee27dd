"""The sync and async clients: thin twins over :class:`~._base.BaseClient`."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from typing import Any

import httpx
import numpy as np

from ._base import INFO_PROBE, Attempts, BaseClient, RetryPolicy
from ._batches import Chunk, PreparedFrames, R, Steps
from ._server import ServerInfo
from ._transport import Answer, KeepAliveConnections, handles
from ._wire import EmbeddingsResult, RewardResult, joined_embeddings, joined_rewards


class RewardClient(BaseClient):
    """Synchronous client with connection pooling, keep-alive, retries and failover.

    Example:
        >>> client = RewardClient("http://127.0.0.1:8000")             # doctest: +SKIP
        >>> result = client.rewards(frames, instruction="hunt a cow")  # doctest: +SKIP
        >>> result.rewards.shape, result.maps.shape                    # doctest: +SKIP
        ((4,), (4, 10, 16))

    Frames larger than the model's input (``/v1/model``'s ``input_size``, read once before the
    first frames are sent) are downsized to it here, with the service's own filter, unless
    ``downsize_frames=False``; a call is split into requests within the service's advertised
    limits, and the maps have the service's grid (10×16 for MineCLIP).
    """

    def __init__(self, *args: Any, transport: httpx.BaseTransport | None = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        # Plain HTTP goes on the client's own kept-alive connections (``._transport`` says
        # why); a caller's transport, https and an environment proxy on httpx.
        self._own = KeepAliveConnections(self.timeout, self.uds) if transport is None else None
        self._own_urls = {url for url in self.base_urls if handles(url)} if self._own else set()
        if transport is None and self.uds:
            transport = httpx.HTTPTransport(uds=self.uds)
        self._http = httpx.Client(timeout=self.timeout, headers=self._headers, transport=transport)

    def close(self) -> None:
        if self._own is not None:
            self._own.close()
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
    ) -> Answer:
        attempts = Attempts(retry or self.retry, path)
        for attempt in attempts:
            url = self._url_for(attempt)
            retry_after = None
            try:
                self.requests_sent += 1
                response = self._send(method, url, path, content, headers)
                ok, error, retry_after = self._check(response)
                if ok is not None:
                    return ok
            except httpx.TransportError as exc:
                error = self._on_transport_error(exc, url)
            if (pause := attempts.failed(attempt, error, retry_after)) is not None:
                time.sleep(pause)
        raise attempts.give_up()

    def _send(
        self, method: str, url: str, path: str, content: bytes | None, headers: dict | None
    ) -> Answer:
        if url in self._own_urls:
            assert self._own is not None  # only then are there URLs it carries
            every = {**self._headers, **(headers or {})}
            return self._own.request(method, url, path, content, every)
        return self._http.request(method, url + path, content=content, headers=headers)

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

        ``options`` are the server's (``kernel``, ``argmax_mask``, ...; ``top_words=k`` adds
        each patch's k most likely words as ``result.top_words``). ``retry`` overrides the
        client's policy for this call (a probe sends one attempt).
        """
        prepared = self._rewards_call(frames, instruction, instructions, target, targets, options)
        parts = self._send_frames(prepared, "/v1/rewards", self._rewards_result, retry)
        return joined_rewards(parts)

    def embeddings(self, frames: Any, *, retry: RetryPolicy | None = None) -> EmbeddingsResult:
        """CLS image embeddings of uint8 RGB frames [N, H, W, 3] → float32 [N, E].

        They depend on the frames only (no target, no vocabulary): the MineCLIP video reward
        (:meth:`mineclip_rewards`) takes windows of them.
        """
        prepared = self._embeddings_call(frames)
        parts = self._send_frames(prepared, "/v1/embeddings", self._embeddings_result, retry)
        return joined_embeddings(parts)

    def _send_frames(
        self,
        prepared: PreparedFrames,
        path: str,
        parse: Callable[[Answer], R],
        retry: RetryPolicy | None,
    ) -> list[R]:
        def send(chunk: Chunk, retry: RetryPolicy | None) -> Answer:
            return self._request("POST", path, chunk.body, chunk.headers, retry)

        return self._send_chunks(prepared, send, parse, retry)

    def _probe_model(self) -> None:
        self.model(retry=INFO_PROBE)

    def targets(self, instruction: str) -> dict[str, Any]:
        """``{"target", "object_centric", "source"}`` for an instruction."""
        return self._request("POST", "/v1/targets", *_json({"instruction": instruction})).json()

    def mineclip_rewards(
        self, embeddings: Any, prompt: str, negative_prompts: Sequence[str] | None = None
    ) -> np.ndarray:
        """MineCLIP video reward of windows of CLS embeddings [B, T, E] → float32 [B]."""
        body, headers = self._mineclip_call(embeddings, prompt, negative_prompts)
        return self._mineclip_result(self._request("POST", "/v1/mineclip-rewards", body, headers))

    def model(self, *, retry: RetryPolicy | None = None) -> dict[str, Any]:
        """What the service has loaded (``synthetic`` true = untrained weights)."""
        return self._remember_model(self._request("GET", "/v1/model", retry=retry).json())

    def server_info(self) -> ServerInfo:
        """Grid, input size and limits of the service (``/v1/model``, read once and kept)."""
        if self._server_info is None:
            self.model()
        return self._known_info()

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
    ) -> Answer:
        attempts = Attempts(retry or self.retry, path)
        for attempt in attempts:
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
            if (pause := attempts.failed(attempt, error, retry_after)) is not None:
                await asyncio.sleep(pause)
        raise attempts.give_up()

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
        prepared = self._rewards_call(frames, instruction, instructions, target, targets, options)
        parts = await self._send_frames(prepared, "/v1/rewards", self._rewards_result, retry)
        return joined_rewards(parts)

    async def embeddings(
        self, frames: Any, *, retry: RetryPolicy | None = None
    ) -> EmbeddingsResult:
        prepared = self._embeddings_call(frames)
        parts = await self._send_frames(prepared, "/v1/embeddings", self._embeddings_result, retry)
        return joined_embeddings(parts)

    async def _send_frames(
        self,
        prepared: PreparedFrames,
        path: str,
        parse: Callable[[Answer], R],
        retry: RetryPolicy | None,
    ) -> list[R]:
        """:meth:`~._base.ClientCore._send_chunks` awaited: the same exchange's steps."""
        steps = Steps(self._exchange(prepared, parse))
        while (step := steps.next()) is not None:
            try:
                if isinstance(step, Chunk):
                    steps.answer(await self._request("POST", path, step.body, step.headers, retry))
                else:
                    await self.model(retry=INFO_PROBE)  # kept: the exchange needs no answer
            except Exception as exc:  # the exchange decides which errors it handles
                steps.fail(exc)
        return steps.results

    async def targets(self, instruction: str) -> dict[str, Any]:
        response = await self._request("POST", "/v1/targets", *_json({"instruction": instruction}))
        return response.json()

    async def mineclip_rewards(
        self, embeddings: Any, prompt: str, negative_prompts: Sequence[str] | None = None
    ) -> np.ndarray:
        body, headers = self._mineclip_call(embeddings, prompt, negative_prompts)
        response = await self._request("POST", "/v1/mineclip-rewards", body, headers)
        return self._mineclip_result(response)

    async def model(self, *, retry: RetryPolicy | None = None) -> dict[str, Any]:
        return self._remember_model((await self._request("GET", "/v1/model", retry=retry)).json())

    async def server_info(self) -> ServerInfo:
        if self._server_info is None:
            await self.model()
        return self._known_info()

    async def health(self) -> bool:
        try:
            return (await self._http.get(self.base_urls[0] + "/readyz")).status_code == 200
        except httpx.TransportError:
            return False


def _json(payload: dict[str, Any]) -> tuple[bytes, dict[str, str]]:
    import json

    return json.dumps(payload).encode(), {"Content-Type": "application/json"}
