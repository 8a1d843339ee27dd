"""Transformer building blocks shared by the CLIP image and text towers.

Parameter names follow OpenAI CLIP / MineCLIP (``attn.in_proj_weight``, ``mlp.c_fc``...) so that
the official checkpoint maps onto them one to one. Attention uses ``scaled_dot_product_attention``
instead of ``nn.MultiheadAttention``: same maths, fused kernels, and batch-first tensors.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from .packed import PackedLinear

QUICK_GELU_SCALE = 1.702


class QuickGELU(nn.Module):
    """CLIP's GELU approximation ``h·σ(1.702h)``; the weights were trained with it."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(QUICK_GELU_SCALE * x)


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

    # Which thirds of the stacked projection each part uses.
    PARTS: ClassVar[dict[str, tuple[int, int]]] = {"qkv": (0, 3), "q": (0, 1), "kv": (1, 3)}

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        self.width = width
        self.heads = heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * width, width))
        self.in_proj_bias = nn.Parameter(torch.empty(3 * width))
        self.out_proj: nn.Module = nn.Linear(width, width)
        self.packed: dict[str, PackedLinear] | None = None

    def project(self, x: torch.Tensor, part: str = "qkv") -> torch.Tensor:
        """Apply one ``part`` ("qkv", "q" or "kv") of the projection: [B, N, D] → [B, N, k·D]."""
        if self.packed is not None:
            return self.packed[part](x)
        start, stop = self.PARTS[part]
        rows = slice(start * self.width, stop * self.width)
        return F.linear(x, self.in_proj_weight[rows], self.in_proj_bias[rows])

    def pack(self, *, rows_hint: int) -> int:
        """Pre-pack every part of the stacked projection for oneDNN (see :mod:`.packed`)."""
        self.packed = {}
        for part, (start, stop) in self.PARTS.items():
            rows = slice(start * self.width, stop * self.width)
            weight, bias = self.in_proj_weight[rows], self.in_proj_bias[rows]
            self.packed[part] = PackedLinear(weight, bias, rows_hint=rows_hint)
        return len(self.packed)

    def forward(self, x: torch.Tensor, *, causal: bool = False) -> torch.Tensor:
        """Full attention over all tokens. x: [B, N, D] → [B, N, D]."""
        q, k, v = self.project(x).split(self.width, dim=-1)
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


def fold_quick_gelu(block: ResidualAttentionBlock) -> None:
    """Rewrite the block's MLP in place so its activation is one fused SiLU.

    ``h·σ(1.702h) = silu(1.702h) / 1.702``, so scaling ``c_fc`` by 1.702 and ``c_proj``'s weight
    by 1/1.702 gives the same MLP with SiLU in place of QuickGELU's three elementwise passes
    (about a fifth of a bfloat16 forward at batch 16 on AMX CPUs). The identity is exact in real
    arithmetic but not in float rounding, so it is meant for float32 weights about to be cast to a
    reduced precision (the rescaled weights are rounded once, like the originals would be);
    float32 inference keeps the literal form and reproduces the reference bit for bit.
    """
    mlp = block.mlp
    c_fc, c_proj = mlp.get_submodule("c_fc"), mlp.get_submodule("c_proj")
    if not isinstance(mlp.get_submodule("gelu"), QuickGELU):
        raise TypeError("block MLP is already folded")
    assert isinstance(c_fc, nn.Linear) and isinstance(c_proj, nn.Linear)
    with torch.no_grad():
        c_fc.weight.mul_(QUICK_GELU_SCALE)
        c_fc.bias.mul_(QUICK_GELU_SCALE)
        c_proj.weight.div_(QUICK_GELU_SCALE)
    mlp.gelu = nn.SiLU()
