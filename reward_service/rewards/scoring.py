"""Scoring: patch features + word features → confidence maps → focal rewards (pure functions).

No state and no model: the inputs are arrays (torch tensors for the features, numpy for maps and
kernels), so every step is testable with plain arrays and the same for every backend. The
softmax and denoising are :mod:`reward_service.rewards.confidence`, the kernels and the reward
:mod:`reward_service.rewards.focal`; this module composes them per frame, each frame scored
against its *own* target's vocabulary, so a frame's result never depends on its batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from .confidence import score_vocabulary
from .focal import focal_rewards

__all__ = ["RewardResult", "ScoredFrames", "TopWords", "score_frames"]

WordFeatures = Callable[[Sequence[str]], torch.Tensor]
"""words → normalised float32 [V, E] (e.g. :meth:`TextFeatures.vocabulary_features`)."""


@dataclass(frozen=True)
class TopWords:
    """The most likely words at each patch of one frame: what its target competes with.

    They come from the same softmax as the frame's map (after denoising, if asked), so the
    target's probability in ``probs`` is the map's value wherever the target is among them.

    Attributes:
        words: the words that appear at some patch, in the vocabulary's order (only those, so
            the answer stays small whatever the vocabulary's size).
        indices: uint16 [rows, cols, k] positions in ``words``, most likely first.
        probs: float32 [rows, cols, k] their probabilities, descending at every patch.
    """

    words: tuple[str, ...]
    indices: np.ndarray
    probs: np.ndarray


@dataclass(frozen=True)
class ScoredFrames:
    """Per-frame outputs of :func:`score_frames`, in frame order.

    Attributes:
        rewards: float32 [N] focal rewards.
        maps: float32 [N, rows, cols] target probability per patch (after denoising, if asked).
        masks: bool [N, rows, cols], patches where the target is the most likely word.
        top_words: N :class:`TopWords` when asked for (``top_words > 0``), else ``None``.
    """

    rewards: np.ndarray
    maps: np.ndarray
    masks: np.ndarray
    top_words: list[TopWords] | None = None


@dataclass(frozen=True)
class RewardResult:
    """The engine's answer: per-frame outputs, in frame order.

    Attributes:
        rewards: float32 [N] focal rewards.
        maps: float32 [N, rows, cols] target probability per patch (after denoising, if asked).
        targets: the target of each frame.
        embeddings: float32 [N, E] CLS embeddings, when asked for.
        synthetic: the weights are untrained: these numbers are not a real reward.
        top_words: per frame, the most likely words at each patch, when asked for.
    """

    rewards: np.ndarray
    maps: np.ndarray
    targets: list[str]
    embeddings: np.ndarray | None
    synthetic: bool
    top_words: list[TopWords] | None = None


@dataclass(frozen=True)
class _GroupScores:
    maps: np.ndarray  # float32 [n, rows, cols]
    masks: np.ndarray  # bool [n, rows, cols]
    top_words: list[TopWords] | None


def _top_words(probs: torch.Tensor, vocabulary: Sequence[str], count: int) -> list[TopWords]:
    """Each frame's ``count`` most likely words per patch, from probs [n, rows, cols, V]."""
    top = torch.topk(probs, min(count, probs.shape[-1]), dim=-1)  # sorted, descending
    out = []
    for indices, values in zip(top.indices.numpy(), top.values.numpy(), strict=True):
        present = np.unique(indices)  # ascending: vocabulary order
        out.append(
            TopWords(
                words=tuple(vocabulary[i] for i in present),
                indices=np.searchsorted(present, indices).astype(np.uint16),  # [rows, cols, k]
                probs=values.astype(np.float32, copy=False),
            )
        )
    return out


def _score_group(
    patch_features: torch.Tensor,
    vocab_features: torch.Tensor,
    target_index: Sequence[int],
    logit_scale: float,
    *,
    denoise: float | None,
    vocabulary: Sequence[str] = (),
    top_words: int = 0,
) -> _GroupScores:
    """One softmax for frames sharing a vocabulary; maps, masks and top words all read it."""
    scores = score_vocabulary(patch_features, vocab_features, logit_scale, denoise=denoise)
    labels = scores.logits.argmax(dim=-1)  # [n, rows, cols]
    rows = torch.arange(len(target_index))
    words = torch.as_tensor(list(target_index), dtype=torch.long)
    maps = scores.probs[rows, ..., words]  # [n, rows, cols]
    masks = labels == words[:, None, None]
    top = _top_words(scores.probs, vocabulary, top_words) if top_words > 0 else None
    return _GroupScores(maps.numpy().astype(np.float32, copy=False), masks.numpy(), top)


def score_frames(
    patch_features: torch.Tensor,
    targets: Sequence[str],
    vocabularies: Sequence[tuple[str, ...]],
    word_features: WordFeatures,
    logit_scale: float,
    kernel: np.ndarray,
    *,
    argmax_mask: bool = False,
    binarize: float | None = None,
    denoise: float | None = None,
    top_words: int = 0,
) -> ScoredFrames:
    """Maps and focal rewards of N frames, each against its own vocabulary.

    Args:
        patch_features: [N, rows, cols, E] unit patch features.
        targets: N targets, each a word of its frame's vocabulary.
        vocabularies: N vocabularies (frames with equal vocabularies share one softmax call).
        word_features: looks up the features of a vocabulary.
        logit_scale: the softmax temperature.
        kernel: float64 [rows, cols] from :func:`~reward_service.rewards.focal.focal_kernel`.
        argmax_mask: count only patches where the target is the most likely word.
        binarize: COPL's binarisation threshold, or ``None``.
        denoise: COPL's prompt-denoising threshold, or ``None``.
        top_words: also return each patch's this many most likely words (0 = none).
    """
    count, rows, cols = patch_features.shape[:3]
    if not len(targets) == len(vocabularies) == count:
        raise ValueError(
            f"{count} frames need as many targets and vocabularies "
            f"(got {len(targets)} and {len(vocabularies)})"
        )
    maps = np.zeros((count, rows, cols), dtype=np.float32)
    masks = np.zeros((count, rows, cols), dtype=bool)
    groups: dict[tuple[str, ...], list[int]] = {}
    for index, vocabulary in enumerate(vocabularies):
        groups.setdefault(vocabulary, []).append(index)
    top: list[TopWords | None] = [None] * count
    for vocabulary, indices in groups.items():
        positions = [vocabulary.index(targets[index]) for index in indices]
        group = _score_group(
            patch_features[indices],
            word_features(vocabulary),
            positions,
            logit_scale,
            denoise=denoise,
            vocabulary=vocabulary,
            top_words=top_words,
        )
        maps[indices], masks[indices] = group.maps, group.masks
        if group.top_words is not None:
            for index, words in zip(indices, group.top_words, strict=True):
                top[index] = words
    rewards = focal_rewards(
        maps, kernel, argmax_masks=masks if argmax_mask else None, binarize=binarize
    )
    top_per_frame = [t for t in top if t is not None] if top_words > 0 else None
    return ScoredFrames(rewards, maps, masks, top_per_frame)
