"""MineCLIP's temporal encoder: the x-transformers 0.27.1 ``ContinuousTransformerWrapper`` it used.

Re-implemented from its maths (no x-transformers dependency): absolute position embedding scaled
by ``width**-0.5``, ``depth`` × [pre-LN attention without biases, pre-LN GLU-SiLU feed-forward],
a final LayerNorm, then the mean over time. Parameter names here are readable; the checkpoint
loader maps x-transformers' ``attn_layers.layers.<i>.<j>`` names onto them.

COPL also runs it on every patch as its own length-1 sequence. There the softmax over one key is
exactly 1, so attention *is* ``to_out(to_v(h))``: :meth:`TemporalEncoder.forward` takes that exact
shortcut and skips the q/k projections.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import TemporalConfig
from .layers import merge_heads, split_heads


class TemporalAttention(nn.Module):
    """Multi-head self-attention over time, no biases (x-transformers ``Attention``)."""

    def __init__(self, width: int, heads: int, head_dim: int) -> None:
        super().__init__()
        inner = heads * head_dim
        self.heads = heads
        self.to_q = nn.Linear(width, inner, bias=False)
        self.to_k = nn.Linear(width, inner, bias=False)
        self.to_v = nn.Linear(width, inner, bias=False)
        self.to_out = nn.Linear(inner, width, bias=False)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """h: [B, L, W] (already normalised) → [B, L, W]."""
        if h.shape[1] == 1:  # one key: softmax weight is exactly 1
            return self.to_out(self.to_v(h))
        q, k, v = (split_heads(proj(h), self.heads) for proj in (self.to_q, self.to_k, self.to_v))
        return self.to_out(merge_heads(F.scaled_dot_product_attention(q, k, v)))


class GluFeedForward(nn.Module):
    """``proj_out(a · SiLU(gate))`` with ``[a, gate] = proj_in(h)`` (x-transformers GLU, swish)."""

    def __init__(self, width: int, mult: int) -> None:
        super().__init__()
        inner = width * mult
        self.proj_in = nn.Linear(width, 2 * inner)
        self.proj_out = nn.Linear(inner, width)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        value, gate = self.proj_in(h).chunk(2, dim=-1)  # [B, L, inner] each
        return self.proj_out(value * F.silu(gate))


class TemporalBlock(nn.Module):
    """One attention layer and one feed-forward layer, both pre-LN with residuals."""

    def __init__(self, width: int, config: TemporalConfig) -> None:
        super().__init__()
        self.attn_norm = nn.LayerNorm(width, eps=1e-5)
        self.attn = TemporalAttention(width, config.heads, config.head_dim)
        self.ff_norm = nn.LayerNorm(width, eps=1e-5)
        self.ff = GluFeedForward(width, config.ff_mult)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.attn_norm(x))
        return x + self.ff(self.ff_norm(x))


class TemporalEncoder(nn.Module):
    """Frame features [B, L, W] → one video feature [B, W] (mean over time)."""

    def __init__(self, width: int, config: TemporalConfig) -> None:
        super().__init__()
        self.config = config
        self.pos_emb = nn.Embedding(config.max_frames, width)
        self.blocks = nn.ModuleList(TemporalBlock(width, config) for _ in range(config.depth))
        self.final_norm = nn.LayerNorm(width, eps=1e-5)
        self.pos_scale = width**-0.5

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: [B, L, W] with 1 ≤ L ≤ max_frames → [B, W]."""
        length = x.shape[1]
        if not 1 <= length <= self.config.max_frames:
            raise ValueError(f"sequence length must be 1..{self.config.max_frames}, got {length}")
        x = x + self.pos_emb.weight[:length] * self.pos_scale
        for block in self.blocks:
            x = block(x)
        return self.final_norm(x).mean(dim=1)
