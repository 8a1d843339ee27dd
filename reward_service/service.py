"""The serving core: engine + micro-batcher + limits, independent of HTTP.

Requests go *decode → resolve → batch (model) → score → encode*. Only the image encoder, the one
expensive step, goes through the shared batcher; scoring is cheap.

All torch work (loading, warm-up, batches, scoring, the video reward) runs on ONE thread, the
model thread: torch's OpenMP pool is per calling thread, and a second thread running torch ops
gives the process two thread teams on the same cores, which slowed the image encoder by ~45 % on
2 cores (measured: 50 ms → 73 ms per bf16 frame). The event loop never runs a torch op.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import torch

from .batching import BatchTiming, MicroBatcher
from .config import Settings
from .engine import FrameFeatures, RewardEngine, RewardOptions, RewardResult
from .errors import NotReadyError
from .models.preprocess import frames_to_tensor

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass
class RewardOutcome:
    """A scored request and where its time went (milliseconds)."""

    result: RewardResult
    timings_ms: dict[str, float] = field(default_factory=dict)


class RewardService:
    """Owns the engine and the batcher for the lifetime of a server process."""

    def __init__(
        self,
        engine: RewardEngine,
        settings: Settings,
        executor: ThreadPoolExecutor | None = None,
    ) -> None:
        self.engine = engine
        self.settings = settings
        self.executor = executor or model_thread()
        batching = settings.batching
        self.batcher: MicroBatcher[torch.Tensor, FrameFeatures] = MicroBatcher(
            self._encode_batch,
            max_batch_size=batching.max_batch_frames,
            max_wait_ms=batching.max_wait_ms,
            max_queue_size=batching.max_queue_frames,
            size_of=lambda frames: int(frames.shape[0]),
            on_batch=self._observe_batch,
            executor=self.executor,
        )
        self.batch_observers: list[Any] = []
        self.draining = False
        self._warm_task: asyncio.Task[None] | None = None

    async def start(self, *, warm_up: bool = True) -> None:
        await self.batcher.start()
        if warm_up:
            self._warm_task = asyncio.create_task(self.on_model_thread(self.engine.warm_up))

    async def stop(self, *, drain_timeout_s: float = 30.0) -> None:
        self.draining = True
        await self.batcher.stop(drain_timeout_s=drain_timeout_s)
        self.executor.shutdown(wait=True, cancel_futures=True)

    async def on_model_thread(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run torch work on the model thread (serialised with the batches)."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.executor, functools.partial(fn, *args, **kwargs))

    @property
    def ready(self) -> bool:
        return self.engine.ready and not self.draining

    def _observe_batch(self, frames: int, seconds: float) -> None:
        for observer in self.batch_observers:
            observer(frames, seconds)

    def _encode_batch(self, items: list[torch.Tensor]) -> list[FrameFeatures]:
        """Worker thread: one model call per frame size for all queued requests."""
        by_shape: dict[tuple[int, ...], list[int]] = {}
        for index, frames in enumerate(items):
            by_shape.setdefault(tuple(frames.shape[1:]), []).append(index)
        results: list[FrameFeatures | None] = [None] * len(items)
        for indices in by_shape.values():
            features = self.engine.encode_frames(torch.cat([items[i] for i in indices]))
            start = 0
            for i in indices:
                count = items[i].shape[0]
                results[i] = features.select(slice(start, start + count))
                start += count
        return [r for r in results if r is not None]

    async def rewards(
        self,
        frames: np.ndarray | Sequence[np.ndarray],
        *,
        targets: str | Sequence[str] | None = None,
        instructions: str | Sequence[str] | None = None,
        options: RewardOptions,
        return_embeddings: bool = False,
    ) -> RewardOutcome:
        """Score a request's frames, sharing the model with concurrent requests."""
        if self.draining:
            raise NotReadyError("the service is shutting down")
        started = time.perf_counter()
        frames_uint8 = await self.on_model_thread(
            frames_to_tensor, frames if isinstance(frames, np.ndarray) else list(frames)
        )
        count = int(frames_uint8.shape[0])
        resolved = await asyncio.to_thread(
            self.engine.resolve_targets, count, targets=targets, instructions=instructions
        )
        resolved_at = time.perf_counter()
        features, timing = await self.batcher.submit(
            frames_uint8, timeout_s=self.settings.batching.request_timeout_s
        )
        encoded_at = time.perf_counter()
        result = await self.on_model_thread(
            self.engine.score, features, resolved, options, return_embeddings=return_embeddings
        )
        done = time.perf_counter()
        return RewardOutcome(
            result, timings_ms=_timings(started, resolved_at, encoded_at, done, timing)
        )

    async def mineclip_rewards(
        self, embeddings: np.ndarray, prompt: str, negative_prompts: Sequence[str] | None
    ) -> np.ndarray:
        if self.draining:
            raise NotReadyError("the service is shutting down")
        return await self.on_model_thread(
            self.engine.mineclip_rewards, embeddings, prompt, negative_prompts
        )


def model_thread() -> ThreadPoolExecutor:
    """The one thread that runs torch in a server process."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="model")


def _timings(
    started: float, resolved: float, encoded: float, done: float, timing: BatchTiming
) -> dict[str, float]:
    return {
        "resolve": round((resolved - started) * 1000, 3),
        "queue": round(timing.queue_s * 1000, 3),
        "model": round(timing.model_s * 1000, 3),
        "score": round((done - encoded) * 1000, 3),
        "total": round((done - started) * 1000, 3),
        "batch_frames": float(timing.batch_units),
    }
