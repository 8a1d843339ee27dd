"""The baseline a user would otherwise write: COPL's own per-step loop, re-created faithfully.

COPL (``segment/modules.py``) runs the ViT with ``nn.MultiheadAttention`` (sequence-first), the
full last block for the CLS token *and* a separate value path that pushes q, k and v through
``out_proj`` (two of them wasted), the x-transformers temporal encoder with full attention even on
length-1 sequences, all in float32, once per env step at batch = number of envs; its vocabulary is
encoded with full 77-token prompts. Same weights as ours, so it also checks our numbers.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from reward_service.models.mineclip import MineCLIP
from reward_service.models.temporal import TemporalEncoder


class NaiveCOPL:
    def __init__(self, model: MineCLIP) -> None:
        self.model = model
        self.attention = []
        for block in model.vision.blocks:
            mha = nn.MultiheadAttention(block.attn.width, block.attn.heads)
            mha.in_proj_weight.data.copy_(block.attn.in_proj_weight.data)
            mha.in_proj_bias.data.copy_(block.attn.in_proj_bias.data)
            mha.out_proj.weight.data.copy_(block.attn.out_proj.weight.data)
            mha.out_proj.bias.data.copy_(block.attn.out_proj.bias.data)
            self.attention.append(mha.to(block.attn.in_proj_weight.device).eval())

    @torch.inference_mode()
    def encode_and_segment(self, pixels: torch.Tensor, text_features: torch.Tensor) -> torch.Tensor:
        """pixels [B, 3, 160, 256] → patch probabilities [B, 10, 16, V], computed as COPL does."""
        vision = self.model.vision
        x = vision.embed_tokens(pixels).permute(1, 0, 2)  # [N, B, D], CLIP's sequence-first layout
        for block, mha in zip(vision.blocks[:-1], self.attention[:-1], strict=True):
            y = block.ln_1(x)
            x = x + mha(y, y, y, need_weights=False)[0]
            x = x + block.mlp(block.ln_2(x))
        last, mha = vision.blocks[-1], self.attention[-1]
        y = last.ln_1(x)
        q, k, v = F.linear(y, mha.in_proj_weight, mha.in_proj_bias).chunk(3, dim=-1)
        q, k, v = mha.out_proj(q), mha.out_proj(k), mha.out_proj(v)  # COPL: all three
        v = x + v
        v = v + last.mlp(last.ln_2(v))
        cls = x + mha(y, y, y, need_weights=False)[0]
        cls = cls + last.mlp(last.ln_2(cls))
        tokens = torch.cat([cls[:1], v[1:]]).permute(1, 0, 2)  # [B, N, D]
        out = vision.ln_post(tokens) @ vision.projection
        batch = out.shape[0]
        patches = out[:, 1:].reshape(batch * 160, 1, -1)
        pooled = temporal_full_attention(self.model.temporal, patches).reshape(batch, 10, 16, -1)
        features = F.normalize(pooled, dim=-1)
        logits = features @ text_features.T
        return torch.softmax(self.model.logit_scale.exp() * logits, dim=-1)


def temporal_full_attention(encoder: TemporalEncoder, x: torch.Tensor) -> torch.Tensor:
    """x-transformers' einsum attention, computed even when L = 1."""
    x = x + encoder.pos_emb.weight[: x.shape[1]] * encoder.pos_scale
    for block in encoder.blocks:
        h = block.attn_norm(x)
        heads = block.attn.heads

        def split(t: torch.Tensor, heads: int = heads) -> torch.Tensor:
            return t.view(t.shape[0], t.shape[1], heads, -1).transpose(1, 2)

        q, k, v = split(block.attn.to_q(h)), split(block.attn.to_k(h)), split(block.attn.to_v(h))
        dots = torch.einsum("bhid,bhjd->bhij", q, k) * q.shape[-1] ** -0.5
        out = torch.einsum("bhij,bhjd->bhid", dots.softmax(dim=-1), v)
        x = x + block.attn.to_out(out.transpose(1, 2).reshape(x.shape[0], x.shape[1], -1))
        x = x + block.ff(block.ff_norm(x))
    return encoder.final_norm(x).mean(dim=1)
