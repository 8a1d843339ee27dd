"""RewardEngine: frames + targets → confidence maps and focal rewards, in process.

The HTTP service is a thin layer over this class; RL code can also use it directly. It is a
composition of four units, each replaceable on its own:

* a **backend** (:class:`~reward_service.backends.VisionLanguageBackend`; MineCLIP by default):
  frames → per-patch features, texts → embeddings;
* **text features** (:class:`~reward_service.text.features.TextFeatures`): prompt ensembles of
  vocabulary words and prompt embeddings, cached in memory and on disk;
* **scoring** (:mod:`reward_service.rewards.scoring`): pure functions from features to maps and
  rewards;
* a **target resolver** (:class:`~reward_service.targets.TargetResolver`): instruction → target.

Work is split the way a batching server needs it:

* :meth:`RewardEngine.encode_frames` — the expensive, option-independent part (the image
  encoder). Frames of many requests can share one call.
* :meth:`RewardEngine.score` — cheap per-request post-processing: vocabulary softmax, denoising,
  masks, focal reward, all on the [N, rows, cols, E] features.

:meth:`RewardEngine.rewards` does both. Each frame's vocabulary is built from its *own* target, so a
frame's result never depends on which other frames share its batch.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import frames as frame_input
from .backends import FrameFeatures, VideoRewardBackend, VisionLanguageBackend
from .backends.hardware import resolve_precision
from .backends.mineclip import TORCH_DTYPES, MineCLIPBackend
from .backends.registry import resolver_domain
from .errors import InvalidInputError, NotObjectCentricError, UnknownOptionError
from .models.checkpoint import LoadedModel, load_model
from .models.config import MINECLIP_ATTN, MineCLIPConfig
from .models.mineclip import ImageTowers, MineCLIP
from .options import (
    DEFAULT_CACHE_DIR,
    MAX_INSTRUCTION_CHARS,
    RewardOptions,
    WeightsKind,
    check_top_words,
)
from .rewards.focal import focal_kernel
from .rewards.scoring import TopWords, score_frames
from .rewards.video import video_reward
from .targets import Resolution, TargetResolver
from .text.cache import TextFeatureCache
from .text.features import TextFeatures, cache_namespace
from .text.vocabulary import build_vocabulary, normalize_word

__all__ = [
    "DEFAULT_TEXT_CACHE_DIR",
    "FrameFeatures",
    "ModelInfo",
    "RewardEngine",
    "RewardOptions",
    "RewardResult",
    "TopWords",
    "normalize_prompt",
]

log = logging.getLogger(__name__)

DTYPES = TORCH_DTYPES  # kept for importers of the first API

DEFAULT_TEXT_CACHE_DIR = DEFAULT_CACHE_DIR / "text"
"""Where :meth:`RewardEngine.from_checkpoint` keeps text features: the server's default too."""


@dataclass(frozen=True)
class ModelInfo:
    """What is loaded, and whether its rewards mean anything (``synthetic`` = untrained)."""

    name: str
    fingerprint: str
    weights: WeightsKind
    synthetic: bool
    source: str
    grid: tuple[int, int]
    embed_dim: int
    vocabulary_size: int
    templates: int
    device: str
    dtype: str
    input_size: tuple[int, int]  # (H, W) every frame is resized to
    backend: str = "custom"  # the backend's kind: mineclip, openclip
    architecture: str = ""  # within that kind: mineclip-attn, ViT-B-16


@dataclass(frozen=True)
class RewardResult:
    """Per-frame outputs, in frame order.

    Attributes:
        rewards: float32 [N] focal rewards.
        maps: float32 [N, H, W] target probability per patch (after denoising, if asked).
        targets: the target of each frame.
        embeddings: float32 [N, E] CLS embeddings, when asked for.
        synthetic: the weights are untrained: these numbers are not a real reward.
        top_words: per frame, the most likely words at each patch, when asked for.
    """

    rewards: np.ndarray
    maps: np.ndarray
    targets: list[str]
    embeddings: np.ndarray | None
    synthetic: bool
    top_words: list[TopWords] | None = None


class RewardEngine:
    """COPL focal rewards from a vision-language backend (plain Python, numpy in and out).

    Args:
        backend: a :class:`~reward_service.backends.VisionLanguageBackend`, or MineCLIP weights
            (:class:`~reward_service.models.checkpoint.LoadedModel`), placed on ``device`` in
            ``dtype`` by :class:`~reward_service.backends.mineclip.MineCLIPBackend`.
        device, dtype: where and in which precision MineCLIP weights run (ignored, and refused
            if not the defaults, when ``backend`` is already a backend).
        cache_dir: directory of the disk text cache, or ``None`` for memory only.
        resolver: instruction → target; by default the rules of the backend kind's domain
            (:func:`~reward_service.backends.registry.resolver_domain`), no LLM.
        text_cache_size: memory LRU bound of each text cache (entries).
        text_cache_disk_bytes: disk bound of each text cache (``None`` = unbounded).
        max_frames_per_forward: frames one backend call gets at most (bounds peak memory).
        batch_invariant: encode every frame in its own backend call, so a frame's features are
            bit-identical whatever else shares its batch, in every precision. Off (the default),
            the image encoder sees whole chunks: faster, but its kernels are chosen by the
            chunk's row count, and reduced precision then rounds differently (README,
            "Batch invariance").
        max_concurrent_encodes: word ensembles computed at once.
        progress: a progress bar on stderr while several words are computed.

    Example:
        >>> import numpy as np
        >>> from reward_service.models.config import TINY
        >>> engine = RewardEngine.from_checkpoint("synthetic:0", config=TINY, cache_dir=None)
        >>> frames = np.zeros((2, 160, 256, 3), dtype=np.uint8)
        >>> result = engine.rewards(frames, instructions=["hunt a cow", "shear a sheep"])
        >>> result.targets, result.maps.shape, result.synthetic
        (['cow', 'sheep'], (2, 10, 16), True)
    """

    def __init__(
        self,
        backend: VisionLanguageBackend | LoadedModel,
        *,
        device: str = "cpu",
        dtype: str = "float32",
        cache_dir: Path | None = None,
        resolver: TargetResolver | None = None,
        text_cache_size: int = 4096,
        text_cache_disk_bytes: int | None = None,
        max_frames_per_forward: int = 32,
        max_concurrent_encodes: int = 2,
        progress: bool = False,
        batch_invariant: bool = False,
    ) -> None:
        if isinstance(backend, LoadedModel):
            placed, concrete = resolve_precision(device, dtype)
            backend = MineCLIPBackend(backend, placed, concrete)
        elif (device, dtype) != ("cpu", "float32"):
            raise InvalidInputError(
                "device and dtype apply to MineCLIP weights; a backend is already placed"
            )
        if max_frames_per_forward < 1:
            raise InvalidInputError("max_frames_per_forward must be >= 1")
        self.backend: VisionLanguageBackend = backend
        # the backend kind's own rules (registry) unless the caller brings a resolver
        self.resolver = resolver or TargetResolver(domain=resolver_domain(backend.info.backend))
        self.max_frames_per_forward = 1 if batch_invariant else max_frames_per_forward
        self.batch_invariant = batch_invariant
        info = backend.info
        self.text = TextFeatures(
            backend.encode_texts,
            backend.prompt_templates,
            cache_namespace(info.fingerprint, info.name, backend.prompt_templates),
            cache_dir=cache_dir,
            cache_size=text_cache_size,
            max_disk_bytes=text_cache_disk_bytes,
            max_concurrent_encodes=max_concurrent_encodes,
            progress=progress,
        )
        self._kernels: dict[str, np.ndarray] = {}
        self._pad_embedding: np.ndarray | None = None
        self._ready = threading.Event()

    @classmethod
    def from_checkpoint(
        cls,
        checkpoint: str | Path,
        *,
        config: MineCLIPConfig = MINECLIP_ATTN,
        allow_unknown_weights: bool = False,
        dtype: str = "auto",
        cache_dir: Path | None = DEFAULT_TEXT_CACHE_DIR,
        progress: bool = True,
        **kwargs: Any,
    ) -> RewardEngine:
        """Load MineCLIP weights (``"synthetic:<seed>"`` or a path to ``attn.pth``) and build an
        engine with the server's defaults: ``auto`` precision and the disk text cache where
        ``reward-service serve`` keeps it (so a second run reads the vocabulary instead of
        recomputing it); a progress bar while words are computed. ``cache_dir=None`` keeps
        features in memory only."""
        started = time.perf_counter()
        loaded = load_model(checkpoint, config=config, allow_unknown_weights=allow_unknown_weights)
        log.info(
            "loaded %s weights from %s (%s) in %.1f s",
            loaded.kind,
            loaded.source,
            loaded.fingerprint,
            time.perf_counter() - started,
        )
        if cache_dir is not None:
            cache_dir = Path(cache_dir).expanduser()
        return cls(loaded, dtype=dtype, cache_dir=cache_dir, progress=progress, **kwargs)

    # ------------------------------------------------------------ MineCLIP internals

    def _mineclip(self) -> MineCLIPBackend:
        if not isinstance(self.backend, MineCLIPBackend):
            raise AttributeError(f"the {self.backend.info.name} backend has no MineCLIP weights")
        return self.backend

    @property
    def loaded(self) -> LoadedModel:
        """The MineCLIP weights (MineCLIP backend only)."""
        return self._mineclip().loaded

    @property
    def model(self) -> MineCLIP:
        """The MineCLIP network (MineCLIP backend only)."""
        return self._mineclip().model

    @property
    def image_towers(self) -> ImageTowers:
        """MineCLIP's image side in the precision it runs in (MineCLIP backend only)."""
        return self._mineclip().image_towers

    @property
    def compute_dtype(self) -> torch.dtype:
        """The image side's torch dtype."""
        return TORCH_DTYPES[self.backend.info.dtype]

    @property
    def device(self) -> torch.device:
        return torch.device(self.backend.info.device)

    @property
    def dtype_name(self) -> str:
        return self.backend.info.dtype

    @property
    def logit_scale(self) -> float:
        """The softmax temperature of patch-word cosines (the backend's)."""
        return self.backend.logit_scale

    @property
    def templates(self) -> tuple[str, ...]:
        return self.backend.prompt_templates

    @property
    def word_features(self) -> TextFeatureCache:
        """The word-feature cache (metrics read its counters)."""
        return self.text.words

    @word_features.setter
    def word_features(self, cache: TextFeatureCache) -> None:
        self.text.words = cache

    @property
    def prompt_embeddings(self) -> TextFeatureCache:
        """The prompt-embedding cache (metrics read its counters)."""
        return self.text.prompts

    @prompt_embeddings.setter
    def prompt_embeddings(self, cache: TextFeatureCache) -> None:
        self.text.prompts = cache

    # ----------------------------------------------------------------- description

    @property
    def info(self) -> ModelInfo:
        backend, info = self.backend, self.backend.info
        return ModelInfo(
            name=info.name,
            fingerprint=info.fingerprint,
            weights=info.weights,
            synthetic=info.synthetic,
            source=info.source,
            grid=backend.grid,
            embed_dim=backend.embed_dim,
            vocabulary_size=len(backend.default_vocabulary),
            templates=len(backend.prompt_templates),
            device=info.device,
            dtype=info.dtype,
            input_size=backend.input_size,
            backend=info.backend,
            architecture=info.architecture or info.name,
        )

    @property
    def synthetic(self) -> bool:
        """Untrained weights: every reward this engine gives is meaningless."""
        return self.backend.info.synthetic

    @property
    def ready(self) -> bool:
        """True once :meth:`warm_up` has finished (the default vocabulary is cached)."""
        return self._ready.is_set()

    def warm_up(
        self, *, progress: bool = False, on_progress: Callable[[int, int], None] | None = None
    ) -> None:
        """Compute (or read from disk) the default vocabulary and the video-reward prompts.

        Args:
            progress: a progress bar on stderr (in-process users).
            on_progress: called ``(done, total)`` words on this thread, first with ``done=0``
                (the server logs it and shows it in ``/readyz``).
        """
        started = time.perf_counter()
        vocabulary = self.backend.default_vocabulary
        words: Sequence[str] | Iterator[str] = vocabulary
        if progress:
            from tqdm import tqdm

            words = tqdm(words, desc="text ensemble", unit="word")
        if on_progress is not None:
            on_progress(0, len(vocabulary))
        for done, word in enumerate(words, start=1):
            self.text.cache_word(word)
            if on_progress is not None:
                on_progress(done, len(vocabulary))
        if isinstance(self.backend, VideoRewardBackend):
            self.text.prompt_features(self.backend.negative_prompts)
        self.pad_embedding()
        self._ready.set()
        log.info(
            "warm-up done in %.1f s (%s)", time.perf_counter() - started, self.text.words.stats
        )

    # ------------------------------------------------------------------- text side

    def vocabulary_words(self, targets: Sequence[str], options: RewardOptions) -> list[str]:
        """Every word :meth:`score` will need features of for these targets, once each."""
        words: dict[str, None] = {}
        for target in dict.fromkeys(targets):
            words.update(dict.fromkeys(self._vocabulary(target, options)))
        return list(words)

    def _vocabulary(self, target: str, options: RewardOptions) -> tuple[str, ...]:
        base = self.backend.default_vocabulary if options.vocabulary is None else options.vocabulary
        return build_vocabulary(target, base, options.extra_words)

    def uncached_words(self, words: Sequence[str]) -> list[str]:
        """The words whose features must still be computed (a prompt ensemble each)."""
        return self.text.uncached_words(words)

    def cache_word(self, word: str) -> None:
        """Compute (or read from disk) one word's feature into the cache."""
        self.text.cache_word(word)

    def cache_prompt(self, prompt: str) -> None:
        """Compute (or read from disk) one prompt's embedding into the cache."""
        self.text.cache_prompt(prompt)

    def video_prompts(self, prompt: str, negatives: Sequence[str] | None = None) -> list[str]:
        """The normalised prompts of a video reward: the task's, then the negatives."""
        if negatives is None:
            negatives = self._video_backend().negative_prompts
        return [normalize_prompt(prompt), *(normalize_prompt(p) for p in negatives)]

    def uncached_prompts(self, prompts: Sequence[str]) -> list[str]:
        """The prompts whose embeddings must still be computed (one text forward each)."""
        return self.text.uncached_prompts(prompts)

    def vocabulary_features(self, words: Sequence[str]) -> torch.Tensor:
        """Normalised ensemble features of ``words``: float32 [V, E]."""
        return self.text.vocabulary_features(words)

    # ------------------------------------------------------------------ image side

    def count_frames(self, frames: np.ndarray | list[np.ndarray]) -> int:
        """Validate numpy frames and count them without torch work (for an event loop), by the
        rules :meth:`prepare_frames` applies."""
        return frame_input.count_frames(frames)

    def prepare_frames(self, frames: Any) -> torch.Tensor:
        """uint8 RGB frames [N, H, W, 3] (array, tensor or list of any sizes) → validated uint8
        tensor [N, *input_size, 3], resized to the backend's input size where needed."""
        return frame_input.frames_to_tensor(frames, self.backend.input_size)

    def fit_frame(self, frame: np.ndarray) -> np.ndarray:
        """One uint8 RGB [H, W, 3] frame → the backend's input size, the resize
        :meth:`encode_frames` would apply (the same result), done early so a large decoded frame
        is dropped at once."""
        return frame_input.resize_uint8(frame, self.backend.input_size)

    def encode_frames(self, frames: Any) -> FrameFeatures:
        """uint8 RGB frames [N, H, W, 3] (array, tensor or list) → :class:`FrameFeatures`."""
        frames_uint8 = self.prepare_frames(frames)
        patch_chunks, cls_chunks = [], []
        for start in range(0, frames_uint8.shape[0], self.max_frames_per_forward):
            chunk = self.backend.encode_frames(
                frames_uint8[start : start + self.max_frames_per_forward]
            )
            patch_chunks.append(chunk.patch_features)
            cls_chunks.append(chunk.cls_embeddings)
        return FrameFeatures(torch.cat(patch_chunks), torch.cat(cls_chunks))

    def pad_embedding(self) -> np.ndarray:
        """CLS embedding of an all-black frame: COPL left-pads short video windows with it."""
        if self._pad_embedding is None:
            black = np.zeros((1, *self.backend.input_size, 3), dtype=np.uint8)
            self._pad_embedding = self.encode_frames(black).cls_embeddings[0].numpy()
        return self._pad_embedding

    # ---------------------------------------------------------------------- targets

    def resolve(self, instruction: str | None = None, *, target: str | None = None) -> Resolution:
        """Instruction (or explicit target) → :class:`~reward_service.targets.Resolution`."""
        return self.resolver.resolve(instruction, target=target)

    def resolve_targets(
        self,
        count: int,
        *,
        targets: str | Sequence[str] | None = None,
        instructions: str | Sequence[str] | None = None,
    ) -> list[str]:
        """One target per frame from exactly one of ``targets`` / ``instructions``.

        Raises:
            NotObjectCentricError: an instruction names no object to centre on.
        """
        if (targets is None) == (instructions is None):
            raise InvalidInputError("give exactly one of targets or instructions")
        given = targets if targets is not None else instructions
        items = [given] * count if isinstance(given, str) else list(given or [])
        if len(items) != count:
            kind = "targets" if targets is not None else "instructions"
            raise InvalidInputError(f"got {len(items)} {kind} for {count} frames")
        resolved: dict[str, str] = {}
        out = []
        for index, item in enumerate(items):
            if targets is not None:
                field = "target" if isinstance(given, str) else f"targets[{index}]"
                out.append(normalize_word(item, field=field))
                continue
            if item not in resolved:
                resolution = self.resolve(item)
                if not resolution.object_centric or resolution.target is None:
                    raise NotObjectCentricError(
                        f"instruction {item!r} is not object-centric (no object to approach); "
                        "a focal reward would be meaningless — pass an explicit target instead",
                        details={"instruction": item, "index": index},
                    )
                resolved[item] = resolution.target
            out.append(resolved[item])
        return out

    # ---------------------------------------------------------------------- scoring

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
            [self._vocabulary(target, options) for target in targets],
            self.text.vocabulary_features,
            self.backend.logit_scale,
            self.kernel(options.kernel),
            argmax_mask=options.argmax_mask,
            binarize=options.binarize,
            denoise=options.denoise,
            top_words=top_words,
        )
        embeddings = features.cls_embeddings.numpy().copy() if return_embeddings else None
        return RewardResult(
            scored.rewards,
            scored.maps,
            list(targets),
            embeddings,
            self.synthetic,
            top_words=scored.top_words,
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
        """Focal rewards and confidence maps for a batch of frames.

        Args:
            frames: uint8 RGB [N, H, W, 3] (numpy/torch) or a list of [H, W, 3] frames.
            targets: one target for all frames or one per frame, or
            instructions: one instruction for all or one per frame (resolved to targets).
            return_embeddings: include the CLS embeddings (for the MineCLIP video reward).
            top_words: also return each patch's this many most likely words (0 = none; at
                most :data:`~reward_service.options.MAX_TOP_WORDS`).
            **options: fields of :class:`RewardOptions` (kernel, argmax_mask, binarize,
                denoise, vocabulary, extra_words).
        """
        reward_options = RewardOptions(**options)
        check_top_words(top_words)  # before the encoder runs
        frames_uint8 = self.prepare_frames(frames)
        resolved = self.resolve_targets(
            frames_uint8.shape[0], targets=targets, instructions=instructions
        )
        features = self.encode_frames(frames_uint8)
        return self.score(
            features,
            resolved,
            reward_options,
            return_embeddings=return_embeddings,
            top_words=top_words,
        )

    # ------------------------------------------------------------ MineCLIP baseline

    def _video_backend(self) -> VideoRewardBackend:
        if not isinstance(self.backend, VideoRewardBackend):
            raise UnknownOptionError(
                f"the {self.backend.info.name} backend has no video reward (MineCLIP has)"
            )
        return self.backend

    def mineclip_rewards(
        self,
        embeddings: np.ndarray | torch.Tensor,
        prompt: str,
        negative_prompts_: Sequence[str] | None = None,
    ) -> np.ndarray:
        """MineCLIP video reward of windows of CLS embeddings.

        Args:
            embeddings: float [B, T, E] (T ≤ 32), e.g. the last 16 frames' ``embeddings``.
            prompt: the task prompt ("hunt a cow").
            negative_prompts_: competing prompts; default COPL's 31.

        Returns:
            float32 [B]: ``max(p_prompt − 1/P, 0)``.
        """
        backend = self._video_backend()
        # A contiguous copy: the input may be read-only or a negative-stride view (torch
        # refuses both).
        window = torch.from_numpy(np.array(embeddings, dtype=np.float32, order="C", copy=True))
        embed_dim, max_frames = backend.embed_dim, backend.max_video_frames
        if window.ndim != 3 or window.shape[-1] != embed_dim or window.shape[0] == 0:
            raise InvalidInputError(
                f"embeddings must be [B, T, {embed_dim}] with B ≥ 1, got {list(window.shape)}"
            )
        if not 1 <= window.shape[1] <= max_frames:
            raise InvalidInputError(
                f"window length T must be 1..{max_frames}, got {window.shape[1]}"
            )
        if not torch.isfinite(window).all():
            raise InvalidInputError("embeddings contain NaN or infinity")
        prompts = self.video_prompts(prompt, negative_prompts_)
        text = torch.from_numpy(self.text.prompt_features(prompts))
        with torch.inference_mode():
            logits = backend.video_logits(window, text)
            return video_reward(logits).numpy().astype(np.float32)


def normalize_prompt(prompt: object) -> str:
    """A non-empty prompt of reasonable length (the tokenizer truncates at 75 tokens anyway)."""
    if not isinstance(prompt, str) or not prompt.strip():
        raise InvalidInputError("prompts must be non-empty strings")
    if len(prompt) > MAX_INSTRUCTION_CHARS:
        raise InvalidInputError(f"prompts are limited to {MAX_INSTRUCTION_CHARS} characters")
    return " ".join(prompt.split())
