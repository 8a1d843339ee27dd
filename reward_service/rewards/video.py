"""The MineCLIP video reward COPL compares against (``CLIPReward._reward``).

The prompt competes with negative prompts in a softmax over the video's logits; the reward is how
much the prompt beats chance: ``max(p_prompt − 1/P, 0)`` (P = 32 in COPL: the prompt and 31
negatives; here P follows the number of prompts actually used).
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import InvalidInputError


def video_windows(embeddings: object, embed_dim: int, max_frames: int) -> torch.Tensor:
    """Windows of CLS embeddings, checked → a contiguous float32 copy [B, T, E] (the input may
    be read-only or a negative-stride view, which torch refuses).

    Raises:
        InvalidInputError: not [B ≥ 1, 1 ≤ T ≤ ``max_frames``, ``embed_dim``], or not finite.
    """
    window = torch.from_numpy(np.array(embeddings, dtype=np.float32, order="C", copy=True))
    if window.ndim != 3 or window.shape[-1] != embed_dim or window.shape[0] == 0:
        raise InvalidInputError(
            f"embeddings must be [B, T, {embed_dim}] with B ≥ 1, got {list(window.shape)}"
        )
    if not 1 <= window.shape[1] <= max_frames:
        raise InvalidInputError(f"window length T must be 1..{max_frames}, got {window.shape[1]}")
    if not torch.isfinite(window).all():
        raise InvalidInputError("embeddings contain NaN or infinity")
    return window


def video_reward(logits: torch.Tensor) -> torch.Tensor:
    """Logits [B, P] with column 0 the prompt → rewards [B] in [0, 1 − 1/P]."""
    probs = torch.softmax(logits.float(), dim=-1)
    return (probs[:, 0] - 1.0 / logits.shape[-1]).clamp(min=0.0)
