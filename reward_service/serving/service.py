"""The serving core: engine + micro-batcher + limits, independent of HTTP.

:class:`RewardService` is the only object the API layer talks to. A scoring request goes through
five named stages:

1. **decode** — wire bytes → uint8 frames (``api/codecs.py``, on the decoding threads), each frame
   fitted to the model input as soon as it is decoded (:meth:`RewardService.fit_frame`);
2. **resolve** — instructions → one target per frame, and the request's new words computed
   within its budget (:meth:`RewardService._resolve`);
3. **encode** — the image encoder, the one expensive step, on every queued frame of every
   request at once: it is the only stage that goes through the shared batcher
   (:meth:`RewardService._encode`);
4. **score** — each request's maps and rewards from its slice of the features
   (:meth:`RewardService._score`), in the same model-thread hop as the encode;
5. **convert** — domain results → wire responses (``api/convert.py``).

All torch work (loading, warm-up, batches, scoring, the video reward) runs on ONE thread, the
model thread: torch's OpenMP pool is per calling thread, and a second thread running torch ops
gives the process two thread teams on the same cores, which slows the image encoder. The event
loop never runs a torch op.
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

from .. import frames as frame_input
from ..config import RequestLimits, Settings
from ..engine import FrameFeatures, ModelInfo, RewardEngine, RewardOptions, RewardResult
from ..errors import InvalidInputError, NotReadyError, RewardServiceError
from ..targets import Resolution
from ..text.budget import TextBudget, client_key
from ..text.cache import CacheStats
from ..text.warm_up import WarmUpProgress
from .batching import BatcherStats, BatchTiming, MicroBatcher

log = logging.getLogger(__name__)

MAX_LOGGED_SIZES = 64
"""Distinct stretched frame sizes logged per process (each once); later ones only in responses."""

T = TypeVar("T")

BatchObserver = Callable[[int, float], None]
"""Called on the model thread after each model batch with (frames, seconds): for metrics."""


@dataclass(frozen=True)
class RewardJob:
    """One request's work for the model thread (``targets=None``: only its CLS embeddings)."""

    frames: np.ndarray | list[np.ndarray]
    count: int
    targets: list[str] | None
    options: RewardOptions
    return_embeddings: bool
    top_words: int = 0  # each patch's most likely words to return (0 = none)


JobOutcome = RewardResult | np.ndarray | RewardServiceError
"""A job's answer: its scores, its CLS embeddings [N, E] (embeddings jobs), or its error."""


@dataclass
class RewardOutcome:
    """A scored request and where its time went (milliseconds)."""

    result: RewardResult
    timings_ms: dict[str, float] = field(default_factory=dict)


@dataclass
class EmbeddingsOutcome:
    """A request's CLS embeddings (float32 [N, E]) and where its time went (milliseconds)."""

    embeddings: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ServiceInfo:
    """What ``GET /v1/model`` describes: the loaded model, readiness and the request limits.

    Attributes:
        model: the loaded weights and their settings (``synthetic`` = untrained).
        ready: warm and not draining.
        pad_embedding: float32 [E] CLS of an all-black frame, once the model is warm (COPL pads
            short video windows with it), else ``None``.
        limits: the per-request limits this service enforces.
    """

    model: ModelInfo
    ready: bool
    pad_embedding: np.ndarray | None
    limits: RequestLimits


@dataclass(frozen=True)
class ServiceStats:
    """Counters read at scrape time (``/metrics``).

    Attributes:
        text_caches: lookups of each text-feature cache (``"words"``, ``"prompts"``).
        batcher: the micro-batcher's outcomes (rejected, expired, failed batches).
        queued_frames: frames waiting for the model now.
    """

    text_caches: dict[str, CacheStats]
    batcher: BatcherStats
    queued_frames: int


class RewardService:
    """Owns the engine and the batcher for the lifetime of a server process.

    Args:
        engine: the loaded engine (tests pass a tiny one).
        settings: batching, limits and pool sizes.
        executor: the model thread (default: a new one); pass the one that loaded the engine.
        on_batch: observer of every model batch (metrics).
    """

    def __init__(
        self,
        engine: RewardEngine,
        settings: Settings,
        executor: ThreadPoolExecutor | None = None,
        *,
        on_batch: BatchObserver | None = None,
    ) -> None:
        self.engine = engine
        self.settings = settings
        self.limits: RequestLimits = settings.limits.for_input(engine.backend.input_size)
        """What requests are held to (the pixel bounds scaled to the backend's input)."""
        self.text_budget = TextBudget(settings.limits.max_new_texts_per_minute)
        self.executor = executor or model_thread()
        batching = settings.batching
        self.batcher: MicroBatcher[RewardJob, JobOutcome] = MicroBatcher(
            self._run_jobs,
            max_batch_size=batch_frames(batching.max_batch_frames, engine),
            max_wait_ms=batching.max_wait_ms,
            max_queue_size=batching.max_queue_frames,
            size_of=lambda job: job.count,
            on_batch=on_batch,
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
        self._draining = False
        self._warm_task: asyncio.Task[None] | None = None
        self.warm_up_progress = WarmUpProgress()  # written on the model thread, read by /readyz
        self._logged_sizes: set[tuple[int, int]] = set()  # stretched frame sizes already logged

    # ------------------------------------------------------------------ lifecycle

    async def start(self, *, warm_up: bool = True) -> None:
        await self.batcher.start()
        if warm_up:
            warm = partial(self.engine.warm_up, on_progress=self.warm_up_progress)
            self._warm_task = asyncio.create_task(self.on_model_thread(warm))

    def drain(self) -> None:
        """Stop taking new work: readiness turns false and new scoring requests get 503
        ``not_ready``, while work already queued still finishes. Idempotent; safe to call from a
        signal handler on the event loop's thread."""
        self._draining = True

    async def stop(self, *, drain_timeout_s: float = 30.0) -> None:
        """Drain, finish the queued batches (up to ``drain_timeout_s``) and stop the threads."""
        self.drain()
        await self.batcher.stop(drain_timeout_s=drain_timeout_s)
        self.executor.shutdown(wait=True, cancel_futures=True)
        for pool in (self.decode_pool, self.resolve_pool):
            pool.shutdown(wait=False, cancel_futures=True)

    @property
    def draining(self) -> bool:
        return self._draining

    @property
    def ready(self) -> bool:
        """The model is warm and the service is not draining: ready to answer fast."""
        return self.engine.ready and not self._draining

    def check_ready(self) -> None:
        """Raise :class:`NotReadyError` saying why the service is not ready (else return)."""
        if self._draining:
            raise NotReadyError("the server is shutting down")
        if not self.engine.ready:
            progress = self.warm_up_progress.snapshot()
            if not progress["total"]:  # the warm-up has not started (or was not asked for)
                raise NotReadyError("warming up the text-feature cache")
            eta = progress["eta_s"]
            left = "" if eta is None else f", about {eta:.0f} s left"
            raise NotReadyError(
                f"warming up the text-feature cache: {progress['done']}/{progress['total']} "
                f"vocabulary words{left}",
                details={"warm_up": progress},
            )

    # ---------------------------------------------------------------- description

    @property
    def model(self) -> ModelInfo:
        """The loaded model (cheap: every response says which weights produced it)."""
        return self.engine.info

    async def info(self) -> ServiceInfo:
        """The model, readiness, the pad embedding (computed on the model thread) and limits."""
        engine = self.engine
        pad = await self.on_model_thread(engine.pad_embedding) if engine.ready else None
        return ServiceInfo(engine.info, self.ready, pad, self.limits)

    def stats(self) -> ServiceStats:
        """Counters for metrics (read without locks: they only ever grow)."""
        caches = {
            "words": self.engine.text.words.stats,
            "prompts": self.engine.text.prompts.stats,
        }
        return ServiceStats(caches, self.batcher.stats, self.batcher.queued_units)

    # ---------------------------------------------------------------------- pools

    async def on_model_thread(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run torch work on the model thread (serialised with the batches)."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.executor, functools.partial(fn, *args, **kwargs))

    async def in_decode_pool(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run a request's CPU work (body parsing, image decoding) on the decoding threads."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.decode_pool, functools.partial(fn, *args, **kwargs))

    # ------------------------------------------------------------- 1. decode

    def fit_frame(self, frame: np.ndarray) -> np.ndarray:
        """Decoding threads: resize one decoded frame to the model input at once.

        The resize is a torch op off the model thread, so it runs with one intra-op thread (a
        per-thread setting): it never starts a second OpenMP team beside the model thread's.
        """
        if torch.get_num_threads() != 1:
            torch.set_num_threads(1)
        return self.engine.fit_frame(frame)

    def stretch_warnings(self, sizes: Sequence[tuple[int, int]]) -> list[str]:
        """The response warnings of a request whose decoded frames had these (H, W) sizes (in
        frame order): one per distinct size whose aspect ratio the resize to the model input
        changes. Each such size is also logged once per process (at most
        :data:`MAX_LOGGED_SIZES` sizes: a client cannot grow the set without bound)."""
        messages, stretched = frame_input.stretch_warnings(sizes, self.model.input_size)
        for height, width in stretched:
            if (height, width) in self._logged_sizes or len(self._logged_sizes) >= MAX_LOGGED_SIZES:
                continue
            self._logged_sizes.add((height, width))
            in_height, in_width = self.model.input_size
            log.warning(
                "frames of %d×%d are stretched to the model's %d×%d (another aspect ratio; "
                "responses carry a warning; logged once per size)",
                height,
                width,
                in_height,
                in_width,
            )
        return messages

    # ------------------------------------------------------------- 2. resolve

    async def resolve(self, instruction: str | None) -> Resolution:
        """Resolve one instruction (rules, or the LLM within its deadline) off the event loop."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(
            self.resolve_pool, self.engine.resolver.resolve, instruction
        )

    async def _resolve(
        self,
        count: int,
        targets: str | Sequence[str] | None,
        instructions: str | Sequence[str] | None,
        options: RewardOptions,
    ) -> list[str]:
        """One target per frame, and the features of the request's new words in the cache."""
        resolve = partial(
            self.engine.resolver.per_frame, count, targets=targets, instructions=instructions
        )
        # Explicit targets are only normalised (microseconds: no thread hop); instructions may
        # go to an LLM resolver, so they resolve in a thread.
        resolved = (
            resolve()
            if instructions is None
            else await asyncio.get_running_loop().run_in_executor(self.resolve_pool, resolve)
        )
        text = self.engine.text
        new_words = text.uncached_words(text.vocabulary_words(resolved, options))
        limit = self.settings.limits.max_new_words_per_request
        await self._cache_texts(new_words, limit, "words", text.cache_word)
        return resolved

    # ------------------------------------------------- 3. encode + 4. score (model thread)

    def _run_jobs(self, jobs: list[RewardJob]) -> list[JobOutcome]:
        """Model thread: encode every queued frame in one forward, then score each job.

        Scoring happens here too, not in a later hop: a later hop would queue behind the next
        batch on the single model thread, and new requests could not even be prepared while a
        batch runs. A job's own bad input fails only that job; a model failure fails the batch.
        """
        outcomes: list[JobOutcome | None] = [None] * len(jobs)
        tensors: list[torch.Tensor] = []
        ready: list[int] = []
        for index, job in enumerate(jobs):
            try:
                tensors.append(self.engine.prepare_frames(job.frames))  # resized to the input
                ready.append(index)
            except RewardServiceError as exc:
                outcomes[index] = exc
        if ready:
            features = self._encode(tensors)
            start = 0
            for index, frames in zip(ready, tensors, strict=True):
                own = features.select(slice(start, start + frames.shape[0]))
                start += frames.shape[0]
                outcomes[index] = self._score(jobs[index], own)
        return [outcome for outcome in outcomes if outcome is not None]

    def _encode(self, tensors: list[torch.Tensor]) -> FrameFeatures:
        """3. encode: the image encoder on the frames of every job of the batch at once."""
        return self.engine.encode_frames(torch.cat(tensors))

    def _score(self, job: RewardJob, features: FrameFeatures) -> JobOutcome:
        """4. score: one job's maps and rewards from its slice of the batch's features."""
        if job.targets is None:  # an embeddings job: the encoder's CLS output is its answer
            return features.cls_embeddings.numpy().copy()
        try:
            return self.engine.score(
                features,
                job.targets,
                job.options,
                return_embeddings=job.return_embeddings,
                top_words=job.top_words,
            )
        except RewardServiceError as exc:
            return exc

    # ------------------------------------------------------------------ requests

    async def rewards(
        self,
        frames: np.ndarray | Sequence[np.ndarray],
        *,
        targets: str | Sequence[str] | None = None,
        instructions: str | Sequence[str] | None = None,
        options: RewardOptions,
        return_embeddings: bool = False,
        top_words: int = 0,
    ) -> RewardOutcome:
        """Score a request's decoded frames, sharing the model with concurrent requests."""
        self._refuse_when_draining()
        started = time.perf_counter()
        frames = frames if isinstance(frames, np.ndarray) else list(frames)
        count = frame_input.count_frames(frames)  # validation without torch (event loop)
        resolved = await self._resolve(count, targets, instructions, options)
        resolved_at = time.perf_counter()
        job = RewardJob(frames, count, resolved, options, return_embeddings, top_words)
        outcome, timing = await self.batcher.submit(
            job, timeout_s=self.settings.batching.request_timeout_s
        )
        if isinstance(outcome, RewardServiceError):
            raise outcome
        assert isinstance(outcome, RewardResult)
        done = time.perf_counter()
        return RewardOutcome(outcome, timings_ms=_timings(started, resolved_at, done, timing))

    async def embeddings(self, frames: np.ndarray | Sequence[np.ndarray]) -> EmbeddingsOutcome:
        """CLS image embeddings of a request's decoded frames (the video reward's input).

        They share the batcher with scoring requests (the same encoder forward), without a
        target, a vocabulary or scoring: the same numbers as ``return_embeddings``.
        """
        self._refuse_when_draining()
        started = time.perf_counter()
        frames = frames if isinstance(frames, np.ndarray) else list(frames)
        count = frame_input.count_frames(frames)  # validation without torch (event loop)
        job = RewardJob(frames, count, None, RewardOptions(), return_embeddings=True)
        outcome, timing = await self.batcher.submit(
            job, timeout_s=self.settings.batching.request_timeout_s
        )
        if isinstance(outcome, RewardServiceError):
            raise outcome
        assert isinstance(outcome, np.ndarray)
        done = time.perf_counter()
        return EmbeddingsOutcome(outcome, timings_ms=_timings(started, started, done, timing))

    async def mineclip_rewards(
        self, embeddings: np.ndarray, prompt: str, negative_prompts: Sequence[str] | None
    ) -> np.ndarray:
        """The MineCLIP video reward of windows of CLS embeddings: float32 [B]."""
        self._refuse_when_draining()
        text = self.engine.text
        prompts = text.video_prompts(prompt, negative_prompts)
        limit = self.settings.limits.max_new_prompts_per_request
        await self._cache_texts(text.uncached_prompts(prompts), limit, "prompts", text.cache_prompt)
        rewards = await self.on_model_thread(
            self.engine.mineclip_rewards, embeddings, prompt, negative_prompts
        )
        if not np.isfinite(rewards).all():  # finite but huge inputs overflow float32 in the model
            raise InvalidInputError("embeddings are out of range: the reward is not finite")
        return rewards

    def _refuse_when_draining(self) -> None:
        if self._draining:
            raise NotReadyError("the service is shutting down")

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
        self.text_budget.take(len(new), client_key.get())  # 429 past the client's budget
        for text in new:
            await self.on_model_thread(cache, text)


def batch_frames(configured: int, engine: RewardEngine) -> int:
    """Frames one model batch gathers: ``batching.max_batch_frames`` within the backend's own
    ``max_batch_frames``. A setting above the backend's maximum is reported (one warning line,
    at startup) and the maximum used: larger batches would only be split into calls of that
    size again, while the batcher's callers wait for the whole batch."""
    most = engine.backend.max_batch_frames
    if configured <= most:
        return configured
    log.warning(
        "batching.max_batch_frames=%d is more than the %s backend takes in one call (its "
        "max_batch_frames, %d): model batches hold at most %d frames",
        configured,
        engine.backend.info.name,
        most,
        most,
    )
    return most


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
