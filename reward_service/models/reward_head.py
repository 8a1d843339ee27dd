"""MineCLIP's reward head for the ``v0-2.t0`` adapter spec.

The video feature is blended with a 2-layer MLP of itself through a learned residual weight
(``s = sigmoid(w)``); the text adapter is the identity. Logits are cosine similarities scaled by
``exp(logit_scale)`` (the official CLIP convention, unlike COPL's raw patch cosines).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class RewardHead(nn.Module):
    """Video adapter + scaled cosine logits against text features."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.video_residual_weight = nn.Parameter(torch.empty(()))
        # Indices match the official checkpoint: 0 Linear, 1 norm slot (Identity), 2 ReLU, 3 Linear.
        self.video_adapter = nn.Sequential(
            nn.Linear(width, width), nn.Identity(), nn.ReLU(), nn.Linear(width, width)
        )

    def adapt_video(self, video_features: torch.Tensor) -> torch.Tensor:
        """[B, E] → [B, E]: ``s·v + (1−s)·MLP(v)``."""
        s = torch.sigmoid(self.video_residual_weight)
        return s * video_features + (1 - s) * self.video_adapter(video_features)

    def logits(
        self, video_features: torch.Tensor, text_features: torch.Tensor, logit_scale: torch.Tensor
    ) -> torch.Tensor:
        """Video [B, E] × text [P, E] → logits [B, P] = exp(scale)·cos(adapted video, text)."""
        video = F.normalize(self.adapt_video(video_features), dim=-1)
        text = F.normalize(text_features, dim=-1)
        return logit_scale.exp() * video @ text.T
