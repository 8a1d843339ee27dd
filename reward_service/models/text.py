"""CLIP's GPT-style causal text tower, as MineCLIP uses it.

The output is the end-of-text (EOT) row after ``ln_final``, projected. Because attention is causal,
positions after the EOT never influence it, so each batch is cut right after its longest EOT:
identical outputs (≤ 2e-6) for a fraction of the 77-token cost (several times faster on the prompt
ensemble).
"""

from __future__ import annotations

import torch
from torch import nn

from .config import TextConfig
from .layers import ResidualAttentionBlock


class TextTransformer(nn.Module):
    """Token ids [B, 77] → text embeddings [B, E] (NOT normalised)."""

    def __init__(self, config: TextConfig, embed_dim: int) -> None:
        super().__init__()
        self.config = config
        self.token_embedding = nn.Embedding(config.vocab_size, config.width)
        self.pos_embed = nn.Parameter(torch.empty(config.context_length, config.width))
        self.blocks = nn.ModuleList(
            ResidualAttentionBlock(config.width, config.heads) for _ in range(config.layers)
        )
        self.ln_final = nn.LayerNorm(config.width, eps=1e-5)
        self.projection = nn.Parameter(torch.empty(config.width, embed_dim))

    def forward(self, token_ids: torch.Tensor, *, truncate: bool = True) -> torch.Tensor:
        """Encode token ids.

        Args:
            token_ids: int64 [B, context_length], EOT (the largest id) marking each prompt's end.
            truncate: drop the positions after the batch's last EOT (exact, much faster).

        Returns:
            [B, E] EOT features @ projection.
        """
        if token_ids.ndim != 2 or token_ids.shape[1] != self.config.context_length:
            raise ValueError(
                f"expected token ids [B, {self.config.context_length}], got {list(token_ids.shape)}"
            )
        eot = token_ids.argmax(dim=-1)  # [B]
        length = int(eot.max()) + 1 if truncate and token_ids.shape[0] else token_ids.shape[1]
        ids = token_ids[:, :length]
        x = self.token_embedding(ids) + self.pos_embed[:length]  # [B, L, W]
        for block in self.blocks:
            x = block(x, causal=True)
        x = self.ln_final(x)
        rows = torch.arange(x.shape[0], device=x.device)
        return x[rows, eot] @ self.projection.to(x.dtype)  # [B, E]
