"""RewardEngine: frames + targets → COPL confidence maps and focal rewards, in process.

The HTTP service is a thin layer over this class; RL code can also use it directly. Work is split
the way a batching server needs it:

* :meth:`RewardEngine.encode_frames` — the expensive, option-independent part (the ViT, the
  temporal encoder on every patch). Frames of many requests can share one call.
* :meth:`RewardEngine.score` — cheap per-request post-processing: vocabulary softmax, denoising,
  masks, focal reward, all on the [N, 10, 16, E] features.

:meth:`RewardEngine.rewards` does both. Each frame's vocabulary is built from its *own* target, so a
frame's result never depends on which other frames share its batch.
"""

from __future__ import annotations

import hashlib
import logging
import re
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from .errors import InvalidInputError, NotObjectCentricError
from .hardware import resolve_precision
from .models.checkpoint import LoadedModel, load_model
from .models.config import MINECLIP_ATTN, MineCLIPConfig
from .models.preprocess import frames_to_tensor, preprocess, resize_uint8
from .models.tokenizer import get_tokenizer
from .options import RewardOptions, WeightsKind
from .rewards.confidence import score_vocabulary
from .rewards.focal import focal_kernel, focal_rewards
from .rewards.video import video_reward
from .targets import Resolution, TargetResolver
from .text_cache import TextFeatureCache
from .vocabulary import (
    build_vocabulary,
    default_vocabulary,
    negative_prompts,
    normalize_word,
    prompt_templates,
)

__all__ = [
    "FrameFeatures",
    "ModelInfo",
    "RewardEngine",
    "RewardOptions",
    "RewardResult",
    "normalize_prompt",
]

log = logging.getLogger(__name__)

DTYPES: dict[str, torch.dtype] = {
    "float32": torch.float32,
    "bfloat16": torch.bfloat16,
    "float16": torch.float16,
}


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


@dataclass(frozen=True)
class FrameFeatures:
    """Output of the image side for N frames (float32, on CPU).

    Attributes:
        patch_features: [N, H, W, E] L2-normalised per-patch features.
        cls_embeddings: [N, E] CLS image embeddings (not normalised), for the video reward.
    """

    patch_features: torch.Tensor
    cls_embeddings: torch.Tensor

    def __len__(self) -> int:
        return self.patch_features.shape[0]

    def select(self, index: slice | Sequence[int]) -> FrameFeatures:
        """The features of a subset of frames (a request's slice of a shared batch)."""
        if isinstance(index, slice):
            return FrameFeatures(self.patch_features[index], self.cls_embeddings[index])
        rows = torch.as_tensor(list(index), dtype=torch.long)
        return FrameFeatures(self.patch_features[rows], self.cls_embeddings[rows])


@dataclass(frozen=True)
class RewardResult:
    """Per-frame outputs, in frame order.

    Attributes:
        rewards: float32 [N] focal rewards.
        maps: float32 [N, H, W] target probability per patch (after denoising, if asked).
        targets: the target of each frame.
        embeddings: float32 [N, E] CLS embeddings, when asked for.
        synthetic: the weights are untrained: these numbers are not a real reward.
    """

    rewards: np.ndarray
    maps: np.ndarray
    targets: list[str]
    embeddings: np.ndarray | None
    synthetic: bool


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-")[:48]


class RewardEngine:
    """COPL focal rewards from MineCLIP (plain Python, numpy in and out).

    Example:
        >>> import numpy as np
        >>> from reward_service.models.config import TINY
        >>> engine = RewardEngine.from_checkpoint("synthetic:0", config=TINY)
        >>> frames = np.zeros((2, 160, 256, 3), dtype=np.uint8)
        >>> result = engine.rewards(frames, instructions=["hunt a cow", "shear a sheep"])
        >>> result.targets, result.maps.shape, result.synthetic
        (['cow', 'sheep'], (2, 10, 16), True)
    """

    def __init__(
        self,
        loaded: LoadedModel,
        *,
        device: str = "cpu",
        dtype: str = "float32",
        cache_dir: Path | None = None,
        resolver: TargetResolver | None = None,
        text_cache_size: int = 4096,
        text_cache_disk_bytes: int | None = None,
        max_frames_per_forward: int = 32,
        max_concurrent_encodes: int = 2,
    ) -> None:
        self.device, dtype = resolve_precision(device, dtype)
        self.loaded = loaded
        self.model = loaded.model.to(self.device).eval()
        self.dtype_name = dtype
        self.compute_dtype = DTYPES[dtype]
        self.image_towers = self.model.image_towers(self.compute_dtype)
        self.resolver = resolver or TargetResolver()
        self.max_frames_per_forward = max_frames_per_forward
        self.templates = prompt_templates()
        self.logit_scale = float(self.model.logit_scale.detach().float().exp().cpu())
        namespace = self._cache_namespace(loaded.fingerprint)
        self.word_features = TextFeatureCache(
            self._encode_word,
            f"{namespace}/words",
            cache_dir,
            text_cache_size,
            max_disk_bytes=text_cache_disk_bytes,
        )
        self.prompt_embeddings = TextFeatureCache(
            self._encode_prompt,
            f"{namespace}/prompts",
            cache_dir,
            text_cache_size,
            max_disk_bytes=text_cache_disk_bytes,
        )
        self._kernels: dict[str, np.ndarray] = {}
        self._pad_embedding: np.ndarray | None = None
        self._ready = threading.Event()
        # New words cost an 85-prompt ensemble each; bound how many run at once.
        self._encode_slots = threading.BoundedSemaphore(max_concurrent_encodes)

    @classmethod
    def from_checkpoint(
        cls,
        checkpoint: str | Path,
        *,
        config: MineCLIPConfig = MINECLIP_ATTN,
        allow_unknown_weights: bool = False,
        **kwargs: Any,
    ) -> RewardEngine:
        """Load weights (``"synthetic:<seed>"`` or a path to ``attn.pth``) and build an engine."""
        started = time.perf_counter()
        loaded = load_model(checkpoint, config=config, allow_unknown_weights=allow_unknown_weights)
        log.info(
            "loaded %s weights from %s (%s) in %.1f s",
            loaded.kind,
            loaded.source,
            loaded.fingerprint,
            time.perf_counter() - started,
        )
        return cls(loaded, **kwargs)

    def _cache_namespace(self, fingerprint: str) -> str:
        digest = hashlib.sha256(
            "\n".join([fingerprint, self.model.config.name, *self.templates]).encode()
        ).hexdigest()[:16]
        return f"{_slug(fingerprint)}-{digest}"

    # ----------------------------------------------------------------- description

    @property
    def info(self) -> ModelInfo:
        return ModelInfo(
            name=self.model.config.name,
            fingerprint=self.loaded.fingerprint,
            weights=self.loaded.kind,
            synthetic=self.loaded.synthetic,
            source=self.loaded.source,
            grid=self.model.grid,
            embed_dim=self.model.config.embed_dim,
            vocabulary_size=len(default_vocabulary()),
            templates=len(self.templates),
            device=str(self.device),
            dtype=self.dtype_name,
        )

    @property
    def ready(self) -> bool:
        """True once :meth:`warm_up` has finished (the default vocabulary is cached)."""
        return self._ready.is_set()

    def warm_up(self, *, progress: bool = False) -> None:
        """Compute (or read from disk) the default vocabulary and the video-reward prompts."""
        started = time.perf_counter()
        words = default_vocabulary()
        iterator: Sequence[str] | Iterator[str] = words
        if progress:
            from tqdm import tqdm

            iterator = tqdm(words, desc="text ensemble", unit="word")
        for word in iterator:
            self.word_features.feature(word)
        self.prompt_embeddings.features(negative_prompts())
        self.pad_embedding()
        self._ready.set()
        log.info(
            "warm-up done in %.1f s (%s)", time.perf_counter() - started, self.word_features.stats
        )

    # ------------------------------------------------------------------- text side

    @torch.inference_mode()
    def _encode_word(self, word: str) -> np.ndarray:
        """COPL's prompt ensemble: normalise each template's embedding, average, renormalise."""
        ids = get_tokenizer().tokenize([t.format(word) for t in self.templates])
        with self._encode_slots:
            embeddings = self.model.encode_text(ids.to(self.device)).float()  # [85, E]
        mean = F.normalize(embeddings, dim=-1).mean(dim=0)
        return F.normalize(mean, dim=-1).cpu().numpy()

    @torch.inference_mode()
    def _encode_prompt(self, prompt: str) -> np.ndarray:
        """A raw (unnormalised) text embedding, as MineCLIP's reward head takes it."""
        ids = get_tokenizer().tokenize([prompt])
        return self.model.encode_text(ids.to(self.device)).float()[0].cpu().numpy()

    def vocabulary_words(self, targets: Sequence[str], options: RewardOptions) -> list[str]:
        """Every word :meth:`score` will need features of for these targets, once each."""
        words: dict[str, None] = {}
        for target in dict.fromkeys(targets):
            words.update(
                dict.fromkeys(build_vocabulary(target, options.vocabulary, options.extra_words))
            )
        return list(words)

    def uncached_words(self, words: Sequence[str]) -> list[str]:
        """The words whose features must still be computed (an 85-prompt ensemble each)."""
        return [word for word in words if not self.word_features.cached(word)]

    def cache_word(self, word: str) -> None:
        """Compute (or read from disk) one word's feature into the cache."""
        self.word_features.feature(word)

    def cache_prompt(self, prompt: str) -> None:
        """Compute (or read from disk) one prompt's embedding into the cache."""
        self.prompt_embeddings.feature(prompt)

    def video_prompts(self, prompt: str, negatives: Sequence[str] | None = None) -> list[str]:
        """The normalised prompts of a video reward: the task's, then the negatives."""
        negatives = negative_prompts() if negatives is None else negatives
        return [normalize_prompt(prompt), *(normalize_prompt(p) for p in negatives)]

    def uncached_prompts(self, prompts: Sequence[str]) -> list[str]:
        """The prompts whose embeddings must still be computed (one text forward each)."""
        return [p for p in dict.fromkeys(prompts) if not self.prompt_embeddings.cached(p)]

    def vocabulary_features(self, words: Sequence[str]) -> torch.Tensor:
        """Normalised ensemble features of ``words``: float32 [V, E]."""
        return torch.from_numpy(self.word_features.features(words))

    # ------------------------------------------------------------------ image side

    def fit_frame(self, frame: np.ndarray) -> np.ndarray:
        """One uint8 RGB [H, W, 3] frame → [160, 256, 3], the resize :meth:`encode_frames`
        would apply (the same result), done early so a large decoded frame is dropped at once."""
        return resize_uint8(frame)

    @torch.inference_mode()
    def encode_frames(self, frames: Any) -> FrameFeatures:
        """uint8 RGB frames [N, H, W, 3] (array, tensor or list) → :class:`FrameFeatures`."""
        frames_uint8 = frames_to_tensor(frames)
        patch_chunks, cls_chunks = [], []
        for start in range(0, frames_uint8.shape[0], self.max_frames_per_forward):
            chunk = frames_uint8[start : start + self.max_frames_per_forward]
            if self.device.type == "cuda":  # page-locked uint8 → asynchronous host-to-device copy
                chunk = chunk.pin_memory()
            pixels = preprocess(chunk, self.model.config.vision_size, self.device)
            cls, patches = self.image_towers(pixels)  # [n, E], [n, H, W, E] float32
            patch_chunks.append(patches.cpu())
            cls_chunks.append(cls.cpu())
        return FrameFeatures(torch.cat(patch_chunks), torch.cat(cls_chunks))

    def pad_embedding(self) -> np.ndarray:
        """CLS embedding of an all-black frame: COPL left-pads short video windows with it."""
        if self._pad_embedding is None:
            black = np.zeros((1, *self.model.config.vision_size, 3), dtype=np.uint8)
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
                out.append(normalize_word(item, field=f"targets[{index}]"))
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
        if name not in self._kernels:
            self._kernels[name] = focal_kernel(name, self.model.grid)
        return self._kernels[name]

    def score(
        self,
        features: FrameFeatures,
        targets: Sequence[str],
        options: RewardOptions | None = None,
        *,
        return_embeddings: bool = False,
    ) -> RewardResult:
        """Maps and rewards for already-encoded frames, one target per frame."""
        options = options or RewardOptions()
        if len(targets) != len(features):
            raise InvalidInputError(f"got {len(targets)} targets for {len(features)} frames")
        rows, cols = self.model.grid
        maps = np.zeros((len(features), rows, cols), dtype=np.float32)
        masks = np.zeros((len(features), rows, cols), dtype=bool)
        groups: dict[tuple[str, ...], list[int]] = {}
        for index, target in enumerate(targets):
            vocab = build_vocabulary(target, options.vocabulary, options.extra_words)
            groups.setdefault(vocab, []).append(index)
        for vocab, indices in groups.items():
            scores = score_vocabulary(
                features.patch_features[indices],
                self.vocabulary_features(vocab),
                self.logit_scale,
                denoise=options.denoise,
            )
            labels = scores.logits.argmax(dim=-1)  # [n, H, W]
            for row, index in enumerate(indices):
                word = vocab.index(targets[index])
                maps[index] = scores.probs[row, ..., word].numpy()
                masks[index] = (labels[row] == word).numpy()
        rewards = focal_rewards(
            maps,
            self.kernel(options.kernel),
            argmax_masks=masks if options.argmax_mask else None,
            binarize=options.binarize,
        )
        embeddings = features.cls_embeddings.numpy().copy() if return_embeddings else None
        return RewardResult(rewards, maps, list(targets), embeddings, self.loaded.synthetic)

    def rewards(
        self,
        frames: Any,
        *,
        targets: str | Sequence[str] | None = None,
        instructions: str | Sequence[str] | None = None,
        return_embeddings: bool = False,
        **options: Any,
    ) -> RewardResult:
        """Focal rewards and confidence maps for a batch of frames.

        Args:
            frames: uint8 RGB [N, H, W, 3] (numpy/torch) or a list of [H, W, 3] frames.
            targets: one target for all frames or one per frame, or
            instructions: one instruction for all or one per frame (resolved to targets).
            return_embeddings: include the CLS embeddings (for the MineCLIP video reward).
            **options: fields of :class:`RewardOptions` (kernel, argmax_mask, binarize,
                denoise, vocabulary, extra_words).
        """
        reward_options = RewardOptions(**options)
        frames_uint8 = frames_to_tensor(frames)
        resolved = self.resolve_targets(
            frames_uint8.shape[0], targets=targets, instructions=instructions
        )
        features = self.encode_frames(frames_uint8)
        return self.score(features, resolved, reward_options, return_embeddings=return_embeddings)

    # ------------------------------------------------------------ MineCLIP baseline

    @torch.inference_mode()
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
        # A contiguous copy: the input may be read-only or a negative-stride view (torch
        # refuses both).
        window = torch.from_numpy(np.array(embeddings, dtype=np.float32, order="C", copy=True))
        embed_dim = self.model.config.embed_dim
        max_frames = self.model.config.temporal.max_frames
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
        text = torch.from_numpy(self.prompt_embeddings.features(prompts)).to(self.device)
        video = self.model.encode_video(window.to(self.device))
        return video_reward(self.model.video_logits(video, text)).cpu().numpy().astype(np.float32)


def normalize_prompt(prompt: object) -> str:
    """A non-empty prompt of reasonable length (the tokenizer truncates at 75 tokens anyway)."""
    if not isinstance(prompt, str) or not prompt.strip():
        raise InvalidInputError("prompts must be non-empty strings")
    if len(prompt) > 1000:
        raise InvalidInputError("prompts are limited to 1000 characters")
    return " ".join(prompt.split())
