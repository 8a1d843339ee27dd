"""MineCLIP (attn variant) assembled from its towers, with the methods COPL's reward needs.

All methods take and return tensors on the model's device; preprocessing of uint8 frames lives in
:mod:`.preprocess` and tokenisation in :mod:`.tokenizer`. Shapes: B batch, T time, P prompts,
E embedding width (512).
"""

from __future__ import annotations

import copy
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from .config import MineCLIPConfig
from .layers import ResidualAttentionBlock, fold_quick_gelu
from .packed import pack_linears, packing_supported
from .reward_head import RewardHead
from .temporal import TemporalEncoder
from .text import TextTransformer
from .vision import VisionOutput, VisionTransformer


def pool_patches(temporal: TemporalEncoder, patch_embeddings: torch.Tensor) -> torch.Tensor:
    """Temporal encoder on every patch as its own length-1 sequence, then L2-normalised (float32).

    patch_embeddings [B, rows, cols, E] → [B, rows, cols, E] unit vectors.
    """
    batch, rows, cols, width = patch_embeddings.shape
    sequences = patch_embeddings.reshape(batch * rows * cols, 1, width)  # [B·H·W, 1, E]
    pooled = temporal(sequences).reshape(batch, rows, cols, width)
    return F.normalize(pooled.float(), dim=-1)


class ImageTowers(nn.Module):
    """The image side of the reward (ViT + temporal encoder), in the precision it runs in.

    Reduced precision converts these weights once (faster than autocast, which re-casts every
    weight on every call) and leaves the text tower in float32, so vocabulary features, cached
    on disk, are the same whatever the image precision.
    """

    def __init__(self, vision: VisionTransformer, temporal: TemporalEncoder) -> None:
        super().__init__()
        self.vision = vision
        self.temporal = temporal

    @property
    def dtype(self) -> torch.dtype:
        return self.vision.conv1.weight.dtype

    def forward(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised pixels [B, 3, 160, 256] → (CLS [B, E], patch features [B, 10, 16, E]),
        both float32."""
        out = self.vision(pixels.to(self.dtype), dense=True)
        assert out.patch_embeddings is not None
        return out.cls_embeddings.float(), pool_patches(self.temporal, out.patch_embeddings)


class MineCLIP(nn.Module):
    """Image, text and temporal towers plus the reward head and the logit scale.

    Example:
        >>> from reward_service.models.config import TINY
        >>> from reward_service.models.synthetic import synthetic_model
        >>> model = synthetic_model(TINY, seed=0)
        >>> out = model.encode_frames(torch.zeros(2, 3, 160, 256))
        >>> tuple(out.cls_embeddings.shape), tuple(out.patch_embeddings.shape)
        ((2, 32), (2, 10, 16, 32))
    """

    def __init__(self, config: MineCLIPConfig) -> None:
        super().__init__()
        self.config = config
        self.vision = VisionTransformer(config.vision, config.embed_dim)
        self.text = TextTransformer(config.text, config.embed_dim)
        self.temporal = TemporalEncoder(config.embed_dim, config.temporal)
        self.reward_head = RewardHead(config.embed_dim)
        self.logit_scale = nn.Parameter(torch.empty(()))

    def image_towers(self, dtype: torch.dtype = torch.float32) -> ImageTowers:
        """The image side, sharing weights in float32 or as a converted copy otherwise."""
        if dtype == torch.float32:
            return ImageTowers(self.vision, self.temporal)
        towers = ImageTowers(copy.deepcopy(self.vision), copy.deepcopy(self.temporal))
        for block in towers.vision.blocks:
            fold_quick_gelu(cast(ResidualAttentionBlock, block))
        towers = towers.to(dtype).eval()
        if packing_supported(self.logit_scale.device, dtype):
            pack_linears(towers, rows_hint=self.config.vision.num_tokens)
        return towers

    @property
    def grid(self) -> tuple[int, int]:
        """(rows, cols) of the patch grid: (10, 16) for 160×256 frames."""
        return self.config.vision.grid

    def encode_frames(self, pixels: torch.Tensor, *, dense: bool = True) -> VisionOutput:
        """Preprocessed frames [B, 3, 160, 256] → CLS [B, E] and raw patch features."""
        return self.vision(pixels, dense=dense)

    def encode_text(self, token_ids: torch.Tensor, *, truncate: bool = True) -> torch.Tensor:
        """Token ids [P, 77] → text embeddings [P, E], NOT normalised."""
        return self.text(token_ids, truncate=truncate)

    def patch_features(self, patch_embeddings: torch.Tensor) -> torch.Tensor:
        """COPL's per-patch features: temporal encoder on each patch alone, L2-normalised.

        Args:
            patch_embeddings: [B, rows, cols, E] from :meth:`encode_frames`.

        Returns:
            [B, rows, cols, E] unit vectors.
        """
        return pool_patches(self.temporal, patch_embeddings)

    def encode_video(self, frame_embeddings: torch.Tensor) -> torch.Tensor:
        """CLS embeddings of a window [B, T, E] → video features [B, E] (before the adapter)."""
        return self.temporal(frame_embeddings)

    def video_logits(
        self, video_features: torch.Tensor, text_embeddings: torch.Tensor
    ) -> torch.Tensor:
        """Video features [B, E] × prompt embeddings [P, E] → logits [B, P] (scaled)."""
        return self.reward_head.logits(video_features, text_embeddings, self.logit_scale)
