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
from functools import partial
from typing import Any, TypeVar

import numpy as np
import torch

from .batching import BatchTiming, MicroBatcher
from .config import Settings
from .engine import RewardEngine, RewardOptions, RewardResult
from .errors import InvalidInputError, NotReadyError, RewardServiceError
from .models.preprocess import count_frames, frames_to_tensor
from .targets import Resolution

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass(frozen=True)
class RewardJob:
    """One request's work for the model thread."""

    frames: np.ndarray | list[np.ndarray]
    count: int
    targets: list[str]
    options: RewardOptions
    return_embeddings: bool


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
        self.batcher: MicroBatcher[RewardJob, RewardResult | RewardServiceError] = MicroBatcher(
            self._run_jobs,
            max_batch_size=batching.max_batch_frames,
            max_wait_ms=batching.max_wait_ms,
            max_queue_size=batching.max_queue_frames,
            size_of=lambda job: job.count,
            on_batch=self._observe_batch,
            executor=self.executor,
        )
        # Decoding and target resolution get their own bounded pools, not asyncio's shared
        # default executor: a hanging LLM then cannot stall other requests' frame decoding, nor
        # a flood of image decoding the target resolution. The resolution pool has more threads
        # than the LLM has call slots, so while every slot waits, the rules still answer at once.
        self.decode_pool = ThreadPoolExecutor(settings.decode_threads, thread_name_prefix="decode")
        self.resolve_pool = ThreadPoolExecutor(
            settings.llm.max_concurrent_calls + 2, thread_name_prefix="resolve"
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
        for pool in (self.decode_pool, self.resolve_pool):
            pool.shutdown(wait=False, cancel_futures=True)

    async def on_model_thread(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run torch work on the model thread (serialised with the batches)."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.executor, functools.partial(fn, *args, **kwargs))

    async def in_decode_pool(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run a request's CPU work (image decoding) on the decoding threads."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.decode_pool, functools.partial(fn, *args, **kwargs))

    async def resolve(self, instruction: str | None) -> Resolution:
        """Resolve one instruction (rules, or the LLM within its deadline) off the event loop."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.resolve_pool, self.engine.resolve, instruction)

    @property
    def ready(self) -> bool:
        return self.engine.ready and not self.draining

    def _observe_batch(self, frames: int, seconds: float) -> None:
        for observer in self.batch_observers:
            observer(frames, seconds)

    def _run_jobs(self, jobs: list[RewardJob]) -> list[RewardResult | RewardServiceError]:
        """Model thread: prepare, encode (one forward for every queued frame) and score.

        Scoring happens here too, not in a later hop: a later hop would queue behind the next
        batch on the single model thread, and new requests could not even be prepared while a
        batch runs. A job's own bad input fails only that job; a model failure fails the batch.
        """
        outcomes: list[RewardResult | RewardServiceError | None] = [None] * len(jobs)
        tensors: list[torch.Tensor] = []
        ready: list[int] = []
        for index, job in enumerate(jobs):
            try:
                tensors.append(frames_to_tensor(job.frames))  # resizes to 160×256
                ready.append(index)
            except RewardServiceError as exc:
                outcomes[index] = exc
        if ready:
            features = self.engine.encode_frames(torch.cat(tensors))
            start = 0
            for index, frames in zip(ready, tensors, strict=True):
                job = jobs[index]
                own = features.select(slice(start, start + frames.shape[0]))
                start += frames.shape[0]
                try:
                    outcomes[index] = self.engine.score(
                        own, job.targets, job.options, return_embeddings=job.return_embeddings
                    )
                except RewardServiceError as exc:
                    outcomes[index] = exc
        return [outcome for outcome in outcomes if outcome is not None]

    def fit_frame(self, frame: np.ndarray) -> np.ndarray:
        """Decoding threads: resize one decoded frame to the model input at once.

        The resize is a torch op off the model thread, so it runs with one intra-op thread (a
        per-thread setting): it never starts a second OpenMP team beside the model thread's.
        """
        if torch.get_num_threads() != 1:
            torch.set_num_threads(1)
        return self.engine.fit_frame(frame)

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
        frames = frames if isinstance(frames, np.ndarray) else list(frames)
        count = count_frames(frames)  # validation without torch: the event loop runs none
        resolve = partial(
            self.engine.resolve_targets, count, targets=targets, instructions=instructions
        )
        # Explicit targets are only normalised (microseconds: no thread hop); instructions may
        # go to an LLM resolver, so they resolve in a thread.
        resolved = (
            resolve()
            if instructions is None
            else await asyncio.get_running_loop().run_in_executor(self.resolve_pool, resolve)
        )
        limits = self.settings.limits
        new_words = self.engine.uncached_words(self.engine.vocabulary_words(resolved, options))
        await self._cache_texts(
            new_words, limits.max_new_words_per_request, "words", self.engine.cache_word
        )
        resolved_at = time.perf_counter()
        job = RewardJob(frames, count, resolved, options, return_embeddings)
        outcome, timing = await self.batcher.submit(
            job, timeout_s=self.settings.batching.request_timeout_s
        )
        if isinstance(outcome, RewardServiceError):
            raise outcome
        done = time.perf_counter()
        return RewardOutcome(outcome, timings_ms=_timings(started, resolved_at, done, timing))

    async def mineclip_rewards(
        self, embeddings: np.ndarray, prompt: str, negative_prompts: Sequence[str] | None
    ) -> np.ndarray:
        if self.draining:
            raise NotReadyError("the service is shutting down")
        prompts = self.engine.video_prompts(prompt, negative_prompts)
        limit = self.settings.limits.max_new_prompts_per_request
        await self._cache_texts(
            self.engine.uncached_prompts(prompts), limit, "prompts", self.engine.cache_prompt
        )
        return await self.on_model_thread(
            self.engine.mineclip_rewards, embeddings, prompt, negative_prompts
        )

    async def _cache_texts(
        self, new: list[str], limit: int, kind: str, cache: Callable[[str], None]
    ) -> None:
        """Compute the features of a request's texts that are new to the cache, one per turn of
        the model thread, before its frames are queued.

        Batches that arrive meanwhile run between two texts, so a request full of new words
        delays other requests by one text's encoding, not by all of them; past the per-request
        budget it is refused before any is computed.
        """
        if len(new) > limit:
            setting = f"limits.max_new_{kind}_per_request"
            raise InvalidInputError(
                f"{len(new)} {kind} are not in the text cache yet; one request may add at most "
                f"{limit} ({setting}, flag --{setting.replace('.', '-').replace('_', '-')}): "
                f"send them over several requests",
                details={"new": len(new), "max": limit, "setting": setting},
            )
        for text in new:
            await self.on_model_thread(cache, text)


def model_thread() -> ThreadPoolExecutor:
    """The one thread that runs torch in a server process."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="model")


def _timings(started: float, resolved: float, done: float, timing: BatchTiming) -> dict[str, float]:
    return {
        "resolve": round((resolved - started) * 1000, 3),
        "queue": round(timing.queue_s * 1000, 3),
        "model": round(timing.model_s * 1000, 3),  # the whole batch: encode + score
        "total": round((done - started) * 1000, 3),
        "batch_frames": float(timing.batch_units),
    }
