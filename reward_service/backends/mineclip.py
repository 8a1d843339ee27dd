"""MineCLIP as a :class:`~reward_service.backends.VisionLanguageBackend` (the first backend).

Wraps the modules of :mod:`reward_service.models` (ViT-B/16 on 160×256 frames, a 10×16 patch
grid, 512-d joint space, COPL's MaskCLIP-style dense features through the temporal encoder) and
the Minecraft vocabulary files (:mod:`reward_service.text.vocabulary`: COPL's 66 keywords, 85 prompt
templates, 31 negative prompts). Also a :class:`~reward_service.backends.VideoRewardBackend`:
MineCLIP's temporal encoder and reward head score windows of frames against prompts.

Precision: the image towers run in the configured dtype (weights converted once; on CPUs with
AMX/AVX-512-BF16 also pre-packed for oneDNN, :mod:`reward_service.models.packed`), the text tower
and the video head stay float32, so text features cached on disk are the same whatever the image
precision.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from ..errors import CheckpointError
from ..models.checkpoint import LoadedModel, check_checkpoint, load_model
from ..models.config import MINECLIP_ATTN, PRESETS, MineCLIPConfig
from ..models.int8 import Int8Towers, int8_towers
from ..models.mineclip import ImageTowers, MineCLIP
from ..models.preprocess import preprocess
from ..models.tokenizer import get_tokenizer
from ..text.features import DEFAULT_TEXT_CACHE_DIR
from ..text.vocabulary import default_vocabulary, negative_prompts, prompt_templates
from . import BackendInfo, FrameFeatures
from .hardware import resolve_precision

if TYPE_CHECKING:
    from ..config import Settings
    from ..engine import RewardEngine

__all__ = [
    "MAX_BATCH_FRAMES",
    "TORCH_DTYPES",
    "MineCLIPBackend",
    "build",
    "check",
    "from_checkpoint",
    "place",
    "resolve_checkpoint",
]

log = logging.getLogger(__name__)

MAX_BATCH_FRAMES = 32
"""Frames per image-tower call: bounds the peak activation memory of one call."""

TORCH_DTYPES: dict[str, torch.dtype] = {
    "float32": torch.float32,
    "bfloat16": torch.bfloat16,
    "float16": torch.float16,
    "int8": torch.float32,  # quantized matrix products; float32 at the towers' boundaries
}


class MineCLIPBackend:
    """MineCLIP weights placed on a device, in a precision.

    Args:
        loaded: the weights (:func:`reward_service.models.checkpoint.load_model`).
        device: a torch device (checked by
            :func:`reward_service.backends.hardware.resolve_precision`).
        dtype: a concrete image-side precision (not ``auto``): a key of :data:`TORCH_DTYPES`.
        max_batch_frames: the most frames one :meth:`encode_frames` call gets.
    """

    def __init__(
        self,
        loaded: LoadedModel,
        device: torch.device,
        dtype: str,
        *,
        max_batch_frames: int = MAX_BATCH_FRAMES,
    ) -> None:
        if max_batch_frames < 1:
            raise ValueError("max_batch_frames must be >= 1")
        self.loaded = loaded
        self.device = torch.device(device)
        self.model: MineCLIP = loaded.model.to(self.device).eval()
        self.image_towers: ImageTowers | Int8Towers = (
            int8_towers(self.model.image_towers(), loaded.model.config.vision_size)
            if dtype == "int8"
            else self.model.image_towers(TORCH_DTYPES[dtype])
        )
        self.max_batch_frames = max_batch_frames
        config = self.model.config
        self.grid: tuple[int, int] = self.model.grid
        self.embed_dim: int = config.embed_dim
        self.input_size: tuple[int, int] = config.vision_size
        self.logit_scale: float = float(self.model.logit_scale.detach().float().exp().cpu())
        self.prompt_templates: tuple[str, ...] = prompt_templates()
        self.default_vocabulary: tuple[str, ...] = default_vocabulary()
        self.negative_prompts: tuple[str, ...] = negative_prompts()
        self.max_video_frames: int = config.temporal.max_frames
        self.info = BackendInfo(
            name=config.name,
            fingerprint=loaded.fingerprint,
            weights=loaded.kind,
            source=loaded.source,
            device=str(self.device),
            dtype=dtype,
            backend="mineclip",
            architecture=config.name,
        )

    @torch.inference_mode()
    def encode_frames(self, frames: torch.Tensor) -> FrameFeatures:
        """uint8 [n, 160, 256, 3] (CPU) → patch features [n, 10, 16, E] (unit) and CLS [n, E]."""
        if self.device.type == "cuda":  # page-locked uint8 → asynchronous host-to-device copy
            frames = frames.pin_memory()
        pixels = preprocess(frames, self.input_size, self.device)  # [n, 3, 160, 256] float32
        cls, patches = self.image_towers(pixels)  # [n, E], [n, 10, 16, E] float32
        return FrameFeatures(patches.cpu(), cls.cpu())

    @torch.inference_mode()
    def encode_texts(self, texts: Sequence[str]) -> torch.Tensor:
        """Prompts → raw text embeddings float32 [P, E] (CLIP BPE, truncated at 77 tokens)."""
        ids = get_tokenizer().tokenize(list(texts))  # [P, 77]
        return self.model.encode_text(ids.to(self.device)).float().cpu()

    @torch.inference_mode()
    def video_logits(self, windows: torch.Tensor, texts: torch.Tensor) -> torch.Tensor:
        """CLS windows [B, T, E] × raw prompt embeddings [P, E] → scaled logits [B, P]."""
        video = self.model.encode_video(windows.to(self.device))  # [B, E]
        return self.model.video_logits(video, texts.to(self.device)).float().cpu()


# ----------------------------------------------------------------------- in-process entry points


def place(loaded: LoadedModel, *, device: str = "cpu", dtype: str = "float32") -> MineCLIPBackend:
    """MineCLIP weights on ``device`` in ``dtype`` (``auto``: the fastest precision the
    hardware runs well; :func:`reward_service.backends.hardware.resolve_precision` refuses the
    rest)."""
    placed, concrete = resolve_precision(device, dtype)
    return MineCLIPBackend(loaded, placed, concrete)


def from_checkpoint(
    checkpoint: str | Path,
    *,
    config: MineCLIPConfig = MINECLIP_ATTN,
    allow_unknown_weights: bool = False,
    device: str = "cpu",
    dtype: str = "auto",
    cache_dir: Path | None = DEFAULT_TEXT_CACHE_DIR,
    progress: bool = True,
    **engine_options: Any,
) -> RewardEngine:
    """Load MineCLIP weights (``"synthetic:<seed>"`` or a path to ``attn.pth``) and build an
    engine with the server's defaults: ``auto`` precision and the disk text cache where
    ``reward-service serve`` keeps it (so a second run reads the vocabulary instead of
    recomputing it); a progress bar while words are computed. ``cache_dir=None`` keeps
    features in memory only; ``engine_options`` go to the engine.

    Example:
        >>> import numpy as np
        >>> from reward_service.models.config import TINY
        >>> engine = from_checkpoint("synthetic:0", config=TINY, cache_dir=None)
        >>> frames = np.zeros((2, 160, 256, 3), dtype=np.uint8)
        >>> result = engine.rewards(frames, instructions=["hunt a cow", "shear a sheep"])
        >>> result.targets, result.maps.shape, result.synthetic
        (['cow', 'sheep'], (2, 10, 16), True)
    """
    from ..engine import RewardEngine  # the one upward import: this builds the in-process API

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
    backend = place(loaded, device=device, dtype=dtype)
    return RewardEngine(backend, cache_dir=cache_dir, progress=progress, **engine_options)


# ------------------------------------------------------- the registry's row (backends/registry.py)


def resolve_checkpoint(settings: Settings) -> str:
    """The checkpoint to load: the configured one, or the official file in the cache.

    Raises:
        CheckpointError: nothing configured and no official weights fetched — never a silent
            fallback to untrained weights.
    """
    if settings.checkpoint:
        return settings.checkpoint
    path = settings.weights_path()
    if path.is_file():
        return str(path)
    raise CheckpointError(
        f"no checkpoint configured and the official MineCLIP weights are not in {path}. "
        "Fetch them with `reward-service weights fetch` (or put attn.pth there), or pass "
        "--checkpoint /path/to/attn.pth; to try the API without real weights use "
        "--checkpoint synthetic:0 (untrained: rewards are meaningless)."
    )


def check(settings: Settings) -> None:
    """A missing, unreadable or unknown (md5) checkpoint, or a bad synthetic seed: one line
    naming the fix (:func:`reward_service.models.checkpoint.check_checkpoint`)."""
    check_checkpoint(
        resolve_checkpoint(settings), allow_unknown_weights=settings.allow_unknown_weights
    )


def build(settings: Settings) -> MineCLIPBackend:
    """The configured MineCLIP weights (preset, md5 rule) on the configured device and dtype."""
    loaded = load_model(
        resolve_checkpoint(settings),
        config=PRESETS[settings.model_preset],
        allow_unknown_weights=settings.allow_unknown_weights,
    )
    return place(loaded, device=settings.device, dtype=settings.dtype)
