"""Confidence maps: per-patch probability of each vocabulary word (as COPL computes them).

Patch features and vocabulary features are unit vectors; their cosines (``patch_logits``, no
scale) go through a softmax with MineCLIP's ``exp(logit_scale)`` (≈100). The target's column of
that softmax is the confidence map. Prompt denoising drops words that are nowhere likely in an
image, so a target absent from the view does not keep a diffuse share of probability.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

DENOISE_SUPPRESSED_LOGIT = -50.0  # COPL's value; ×100 in the softmax → probability exactly 0


@dataclass(frozen=True)
class VocabularyScores:
    """Per-patch scores of one group of frames against one vocabulary.

    Attributes:
        logits: [N, H, W, V] cosines (after denoising, if it was applied).
        probs: [N, H, W, V] softmax over the vocabulary.
        suppressed: [N, V] bool, words removed by denoising (all False without it).
    """

    logits: torch.Tensor
    probs: torch.Tensor
    suppressed: torch.Tensor


def score_vocabulary(
    patch_features: torch.Tensor,
    vocab_features: torch.Tensor,
    logit_scale: float,
    *,
    denoise: float | None = None,
) -> VocabularyScores:
    """Softmax over the vocabulary for every patch, optionally with COPL's prompt denoising.

    Args:
        patch_features: [N, H, W, E] L2-normalised patch features.
        vocab_features: [V, E] L2-normalised word features.
        logit_scale: ``exp(logit_scale)`` of the model (the softmax temperature).
        denoise: threshold in (0, 1]: a word whose maximum probability over an image's patches is
            below it gets logit −50 at every patch of that image, then probabilities are
            recomputed (if every word is suppressed they become uniform).
    """
    logits = patch_features.float() @ vocab_features.float().T  # [N, H, W, V]
    probs = torch.softmax(logit_scale * logits, dim=-1)
    suppressed = torch.zeros(logits.shape[0], logits.shape[-1], dtype=torch.bool)
    if denoise:
        max_prob = probs.flatten(1, 2).amax(dim=1)  # [N, V]
        suppressed = max_prob < denoise
        logits = torch.where(suppressed[:, None, None, :], DENOISE_SUPPRESSED_LOGIT, logits)
        probs = torch.softmax(logit_scale * logits, dim=-1)
    return VocabularyScores(logits=logits, probs=probs, suppressed=suppressed)
