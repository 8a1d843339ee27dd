"""The MineCLIP video reward COPL compares against (``CLIPReward._reward``).

The prompt competes with negative prompts in a softmax over the video's logits; the reward is how
much the prompt beats chance: ``max(p_prompt − 1/P, 0)`` (P = 32 in COPL: the prompt and 31
negatives; here P follows the number of prompts actually used).
"""

from __future__ import annotations

import torch


def video_reward(logits: torch.Tensor) -> torch.Tensor:
    """Logits [B, P] with column 0 the prompt → rewards [B] in [0, 1 − 1/P]."""
    probs = torch.softmax(logits.float(), dim=-1)
    return (probs[:, 0] - 1.0 / logits.shape[-1]).clamp(min=0.0)
