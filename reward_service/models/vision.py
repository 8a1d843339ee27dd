"""ViT-B/16 image tower of MineCLIP, with COPL's MaskCLIP-style dense patch path.

One forward returns both outputs COPL needs, sharing blocks 0–10:

* the CLS embedding (the official path: full attention in every block), used by the MineCLIP
  video reward;
* one feature per 16×16 patch from the *value path* of the last block (no attention mixing: each
  patch only passes through W_v, W_out, the residual and the MLP), which is what makes the
  per-patch features text-aligned (MaskCLIP).

The last block is computed once for both: only the CLS row needs a query, and only the patch rows
need the value path, so nothing is computed twice and nothing is wasted (COPL's code projects q, k
and v through ``out_proj`` and discards two of them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from .config import VisionConfig
from .layers import ResidualAttentionBlock, merge_heads, split_heads


@dataclass(frozen=True)
class VisionOutput:
    """What one image forward produces.

    Attributes:
        cls_embeddings: [B, E] CLS image embedding ``ln_post(x_cls) @ projection``, NOT normalised.
        patch_embeddings: [B, rows, cols, E] dense value-path features (before the temporal
            encoder), or ``None`` when the dense path was not asked for.
    """

    cls_embeddings: torch.Tensor
    patch_embeddings: torch.Tensor | None


class VisionTransformer(nn.Module):
    """CLIP ViT with MineCLIP's 160×256 input (pos_embed stored at 161 tokens)."""

    def __init__(self, config: VisionConfig, embed_dim: int) -> None:
        super().__init__()
        self.config = config
        width = config.width
        self.conv1 = nn.Conv2d(3, width, config.patch_size, stride=config.patch_size, bias=False)
        self.cls_token = nn.Parameter(torch.empty(width))
        self.pos_embed = nn.Parameter(torch.empty(config.num_tokens, width))
        self.ln_pre = nn.LayerNorm(width, eps=1e-5)
        self.blocks = nn.ModuleList(
            ResidualAttentionBlock(width, config.heads) for _ in range(config.layers)
        )
        self.ln_post = nn.LayerNorm(width, eps=1e-5)
        self.projection = nn.Parameter(torch.empty(width, embed_dim))

    def embed_tokens(self, pixels: torch.Tensor) -> torch.Tensor:
        """Patchify and add CLS + positions. pixels [B, 3, 160, 256] → tokens [B, 161, D]."""
        patches = self.conv1(pixels)  # [B, D, rows, cols]
        patches = patches.flatten(2).transpose(1, 2)  # [B, rows·cols, D], row-major
        cls = self.cls_token.to(patches.dtype).expand(patches.shape[0], 1, -1)  # [B, 1, D]
        tokens = torch.cat([cls, patches], dim=1) + self.pos_embed.to(patches.dtype)
        return self.ln_pre(tokens)

    def last_block(self, x: torch.Tensor, dense: bool) -> torch.Tensor:
        """Last block: official attention for CLS, value path for patches.

        Args:
            x: [B, N, D] residual stream entering the last block.
            dense: also compute the patch rows.

        Returns:
            [B, 1, D] (CLS only) or [B, N, D] (CLS row then value-path patch rows).
        """
        block = cast(ResidualAttentionBlock, self.blocks[-1])
        attn = block.attn
        width = attn.width
        y = block.ln_1(x)  # [B, N, D]
        q_cls = attn.project(y[:, :1], "q")  # [B, 1, D]
        k, v = attn.project(y, "kv").split(width, dim=-1)  # [B, N, D] each
        heads = attn.heads
        cls_attended = F.scaled_dot_product_attention(
            split_heads(q_cls, heads), split_heads(k, heads), split_heads(v, heads)
        )  # [B, h, 1, d]
        cls = block.feed_forward(x[:, :1] + attn.out_proj(merge_heads(cls_attended)))
        if not dense:
            return cls
        patches = block.feed_forward(x[:, 1:] + attn.out_proj(v[:, 1:]))  # [B, N-1, D]
        return torch.cat([cls, patches], dim=1)

    def forward(self, pixels: torch.Tensor, *, dense: bool = True) -> VisionOutput:
        """Encode preprocessed frames.

        Args:
            pixels: [B, 3, H, W] normalised float frames at the configured resolution.
            dense: compute the per-patch value-path features too.
        """
        expected = (3, self.config.image_height, self.config.image_width)
        if tuple(pixels.shape[1:]) != expected:
            raise ValueError(f"expected pixels [B, {expected}], got {list(pixels.shape)}")
        x = self.embed_tokens(pixels)
        for block in self.blocks[:-1]:
            x = block(x)
        x = self.ln_post(self.last_block(x, dense)) @ self.projection.to(x.dtype)  # [B, 1|N, E]
        patches = None
        if dense:
            rows, cols = self.config.grid
            patches = x[:, 1:].reshape(x.shape[0], rows, cols, -1)  # [B, rows, cols, E]
        return VisionOutput(cls_embeddings=x[:, 0], patch_embeddings=patches)
