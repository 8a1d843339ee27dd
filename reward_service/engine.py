"""RewardEngine: frames + targets → confidence maps and focal rewards, in process.

The HTTP service is a thin layer over this class; RL code can use it directly
(:func:`reward_service.backends.mineclip.from_checkpoint`). It composes four replaceable units:
a **backend** (:class:`~reward_service.backends.VisionLanguageBackend`: frames → patch features,
texts → embeddings), the **text side** (``engine.text``,
:class:`~reward_service.text.features.TextFeatures`: each target's vocabulary and the cached
features of its words and prompts), **scoring** (:mod:`reward_service.rewards.scoring`, pure
functions) and a **target resolver** (:class:`~reward_service.targets.TargetResolver`).

Work is split the way a batching server needs it: :meth:`RewardEngine.encode_frames` is the
expensive, option-independent part (frames of many requests share one call),
:meth:`RewardEngine.score` the cheap per-request part; :meth:`RewardEngine.rewards` does both.
Each frame is scored against its *own* target's vocabulary, so its result never depends on which
other frames share its batch.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import frames as frame_input
from .backends import FrameFeatures, ModelInfo, VideoRewardBackend, VisionLanguageBackend
from .backends.registry import resolver_domain
from .errors import InvalidInputError, UnknownOptionError
from .options import RewardOptions, check_top_words
from .rewards.focal import focal_kernel
from .rewards.scoring import RewardResult, TopWords, score_frames
from .rewards.video import video_reward, video_windows
from .targets import TargetResolver
from .text.features import TextFeatures, cache_namespace

__all__ = [  # the engine with the types of its answers: the in-process API in one import
    "FrameFeatures",
    "ModelInfo",
    "RewardEngine",
    "RewardOptions",
    "RewardResult",
    "TopWords",
]

log = logging.getLogger(__name__)


class RewardEngine:
    """COPL focal rewards from a vision-language backend (plain Python, numpy in and out).

    Args:
        backend: already placed (:func:`reward_service.backends.mineclip.place` places MineCLIP).
        cache_dir, text_cache_size, text_cache_disk_bytes, max_concurrent_encodes, progress:
            the text side's disk cache (``None``: memory only), bounds and progress bar
            (:class:`~reward_service.text.features.TextFeatures`).
        resolver: instruction → target; by default the rules of the backend kind's domain
            (:func:`~reward_service.backends.registry.resolver_domain`), no LLM.
        batch_invariant: encode every frame in its own backend call, so a frame's features are
            bit-identical whatever else shares its batch, in every precision. Off (the default),
            the backend gets chunks of up to its ``max_batch_frames``: faster, but its kernels
            are chosen by the chunk's row count, and reduced precision then rounds differently
            (README, "Batch invariance").
    """

    def __init__(
        self,
        backend: VisionLanguageBackend,
        *,
        cache_dir: Path | None = None,
        resolver: TargetResolver | None = None,
        text_cache_size: int = 4096,
        text_cache_disk_bytes: int | None = None,
        max_concurrent_encodes: int = 2,
        progress: bool = False,
        batch_invariant: bool = False,
    ) -> None:
        if backend.max_batch_frames < 1:
            raise InvalidInputError("a backend's max_batch_frames must be >= 1")
        self.backend = backend
        # the backend kind's own rules (registry) unless the caller brings a resolver
        self.resolver = resolver or TargetResolver(domain=resolver_domain(backend.info.backend))
        self.batch_invariant = batch_invariant
        info, templates = backend.info, backend.prompt_templates
        negatives = backend.negative_prompts if isinstance(backend, VideoRewardBackend) else None
        self.text = TextFeatures(  # the backend's text side, cached under its weights' namespace
            backend.encode_texts,
            templates,
            cache_namespace(info.fingerprint, info.name, templates),
            default_vocabulary=backend.default_vocabulary,
            negative_prompts=negatives,
            model=info.name,
            cache_dir=cache_dir,
            cache_size=text_cache_size,
            max_disk_bytes=text_cache_disk_bytes,
            max_concurrent_encodes=max_concurrent_encodes,
            progress=progress,
        )
        self._kernels: dict[str, np.ndarray] = {}
        self._pad_embedding: np.ndarray | None = None
        self._ready = threading.Event()

    @property
    def frames_per_call(self) -> int:
        """Frames one backend call gets at most: the backend's maximum (1: batch-invariant)."""
        return 1 if self.batch_invariant else self.backend.max_batch_frames

    @property
    def info(self) -> ModelInfo:
        """The backend's description with the text side's vocabulary size."""
        return ModelInfo.of(self.backend, vocabulary_size=len(self.text.default_vocabulary))

    @property
    def ready(self) -> bool:
        """True once :meth:`warm_up` has finished (the default vocabulary is cached)."""
        return self._ready.is_set()

    def warm_up(
        self, *, progress: bool = False, on_progress: Callable[[int, int], None] | None = None
    ) -> None:
        """The text side's warm-up (:meth:`TextFeatures.warm_up`; the server shows
        ``on_progress`` in its log and ``/readyz``), then the pad embedding."""
        started = time.perf_counter()
        self.text.warm_up(progress=progress, on_progress=on_progress)
        self.pad_embedding()
        self._ready.set()
        log.info(
            "warm-up done in %.1f s (%s)", time.perf_counter() - started, self.text.words.stats
        )

    def prepare_frames(self, frames: Any) -> torch.Tensor:
        """uint8 RGB frames [N, H, W, 3] (array, tensor or list of any sizes) → validated uint8
        tensor [N, *input_size, 3], resized to the backend's input size where needed."""
        return frame_input.frames_to_tensor(frames, self.backend.input_size)

    def fit_frame(self, frame: np.ndarray) -> np.ndarray:
        """One uint8 RGB [H, W, 3] frame → the backend's input size, the resize
        :meth:`encode_frames` would apply, done early so a large decoded frame is dropped."""
        return frame_input.resize_uint8(frame, self.backend.input_size)

    def encode_frames(self, frames: Any) -> FrameFeatures:
        """uint8 RGB frames [N, H, W, 3] (array, tensor or list) → :class:`FrameFeatures`, in
        backend calls of at most :attr:`frames_per_call` frames."""
        frames_uint8, step = self.prepare_frames(frames), self.frames_per_call
        chunks = [
            self.backend.encode_frames(frames_uint8[start : start + step])
            for start in range(0, frames_uint8.shape[0], step)
        ]
        patches = torch.cat([chunk.patch_features for chunk in chunks])
        return FrameFeatures(patches, torch.cat([chunk.cls_embeddings for chunk in chunks]))

    def pad_embedding(self) -> np.ndarray:
        """CLS embedding of an all-black frame: COPL left-pads short video windows with it."""
        if self._pad_embedding is None:
            black = np.zeros((1, *self.backend.input_size, 3), dtype=np.uint8)
            self._pad_embedding = self.encode_frames(black).cls_embeddings[0].numpy()
        return self._pad_embedding

    def kernel(self, name: str) -> np.ndarray:
        """The focal kernel ``name`` on the backend's grid (computed once)."""
        if name not in self._kernels:
            self._kernels[name] = focal_kernel(name, self.backend.grid)
        return self._kernels[name]

    def score(
        self,
        features: FrameFeatures,
        targets: Sequence[str],
        options: RewardOptions | None = None,
        *,
        return_embeddings: bool = False,
        top_words: int = 0,
    ) -> RewardResult:
        """Maps and rewards for already-encoded frames, one target per frame."""
        options = options or RewardOptions()
        check_top_words(top_words)
        if len(targets) != len(features):
            raise InvalidInputError(f"got {len(targets)} targets for {len(features)} frames")
        scored = score_frames(
            features.patch_features,
            targets,
            [self.text.vocabulary(target, options) for target in targets],
            self.text.vocabulary_features,
            self.backend.logit_scale,
            self.kernel(options.kernel),
            argmax_mask=options.argmax_mask,
            binarize=options.binarize,
            denoise=options.denoise,
            top_words=top_words,
        )
        embeddings = features.cls_embeddings.numpy().copy() if return_embeddings else None
        synthetic = self.backend.info.synthetic
        return RewardResult(
            scored.rewards, scored.maps, list(targets), embeddings, synthetic, scored.top_words
        )

    def rewards(
        self,
        frames: Any,
        *,
        targets: str | Sequence[str] | None = None,
        instructions: str | Sequence[str] | None = None,
        return_embeddings: bool = False,
        top_words: int = 0,
        **options: Any,
    ) -> RewardResult:
        """Focal rewards and confidence maps of uint8 RGB frames [N, H, W, 3] (numpy/torch, or
        a list of [H, W, 3]), for one target or instruction for all frames or one per frame.
        ``return_embeddings`` adds the CLS embeddings (the video reward's input), ``top_words``
        each patch's most likely words (0 = none, at most
        :data:`~reward_service.options.MAX_TOP_WORDS`); ``options`` are :class:`RewardOptions`
        fields (kernel, argmax_mask, binarize, denoise, vocabulary, extra_words)."""
        reward_options = RewardOptions(**options)
        check_top_words(top_words)  # before the encoder runs
        frames_uint8 = self.prepare_frames(frames)
        count = frames_uint8.shape[0]
        resolved = self.resolver.per_frame(count, targets=targets, instructions=instructions)
        features = self.encode_frames(frames_uint8)
        return self.score(
            features,
            resolved,
            reward_options,
            return_embeddings=return_embeddings,
            top_words=top_words,
        )

    def mineclip_rewards(
        self,
        embeddings: np.ndarray | torch.Tensor,
        prompt: str,
        negative_prompts_: Sequence[str] | None = None,
    ) -> np.ndarray:
        """MineCLIP video reward of windows of CLS embeddings float [B, T, E] (T ≤ the
        backend's ``max_video_frames``, e.g. the last 16 frames' ``embeddings``) against the
        task ``prompt`` and competing prompts (default COPL's 31) → float32 [B]:
        ``max(p_prompt − 1/P, 0)``."""
        backend = self.backend
        if not isinstance(backend, VideoRewardBackend):
            raise UnknownOptionError(
                f"the {backend.info.name} backend has no video reward (MineCLIP has)"
            )
        window = video_windows(embeddings, backend.embed_dim, backend.max_video_frames)
        prompts = self.text.video_prompts(prompt, negative_prompts_)
        text = torch.from_numpy(self.text.prompt_features(prompts))
        with torch.inference_mode():
            return video_reward(backend.video_logits(window, text)).numpy().astype(np.float32)
