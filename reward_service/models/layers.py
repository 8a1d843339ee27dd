"""Transformer building blocks shared by the CLIP image and text towers.

Parameter names follow OpenAI CLIP / MineCLIP (``attn.in_proj_weight``, ``mlp.c_fc``...) so that
the official checkpoint maps onto them one to one. Attention uses ``scaled_dot_product_attention``
instead of ``nn.MultiheadAttention``: same maths, fused kernels, and batch-first tensors.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
import torch.nn.functional as F
from torch import nn


class QuickGELU(nn.Module):
    """CLIP's GELU approximation ``h·σ(1.702h)``; the weights were trained with it."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(1.702 * x)


def split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """[B, N, D] → [B, heads, N, D/heads]."""
    batch, tokens, width = x.shape
    return x.view(batch, tokens, heads, width // heads).transpose(1, 2)


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    """[B, heads, N, d] → [B, N, heads·d]."""
    batch, heads, tokens, head_dim = x.shape
    return x.transpose(1, 2).reshape(batch, tokens, heads * head_dim)


class SelfAttention(nn.Module):
    """Multi-head self-attention with ``nn.MultiheadAttention``'s parameter layout.

    ``in_proj_weight`` stacks ``[W_q; W_k; W_v]`` by rows, exactly as the checkpoint stores it.
    """

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        self.width = width
        self.heads = heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * width, width))
        self.in_proj_bias = nn.Parameter(torch.empty(3 * width))
        self.out_proj = nn.Linear(width, width)

    def project(self, x: torch.Tensor, which: slice) -> torch.Tensor:
        """Apply rows ``which`` of the stacked q/k/v projection: [B, N, D] → [B, N, k·D]."""
        return F.linear(x, self.in_proj_weight[which], self.in_proj_bias[which])

    def forward(self, x: torch.Tensor, *, causal: bool = False) -> torch.Tensor:
        """Full attention over all tokens. x: [B, N, D] → [B, N, D]."""
        q, k, v = self.project(x, slice(None)).split(self.width, dim=-1)
        q, k, v = (split_heads(t, self.heads) for t in (q, k, v))  # [B, h, N, d]
        out = F.scaled_dot_product_attention(q, k, v, is_causal=causal)
        return self.out_proj(merge_heads(out))


class ResidualAttentionBlock(nn.Module):
    """Pre-LN transformer block: ``x += attn(ln_1(x)); x += mlp(ln_2(x))``."""

    def __init__(self, width: int, heads: int, mlp_ratio: int = 4) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(width, eps=1e-5)
        self.attn = SelfAttention(width, heads)
        self.ln_2 = nn.LayerNorm(width, eps=1e-5)
        hidden = width * mlp_ratio
        self.mlp = nn.Sequential(
            OrderedDict(
                c_fc=nn.Linear(width, hidden),
                gelu=QuickGELU(),
                c_proj=nn.Linear(hidden, width),
            )
        )

    def feed_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The MLP half of the block, residual included. x: [B, N, D] → [B, N, D]."""
        return x + self.mlp(self.ln_2(x))

    def forward(self, x: torch.Tensor, *, causal: bool = False) -> torch.Tensor:
        x = x + self.attn(self.ln_1(x), causal=causal)
        return self.feed_forward(x)
