"""Map quality measured in process, on the service's own path (for the trainer's log and tests).

The maps come from what ``reward-service serve`` runs: :meth:`OpenCLIPBackend.encode_frames`,
the prompt ensemble of :class:`~reward_service.text_features.TextFeatures` over the backend's
templates, and :func:`~reward_service.scoring.target_maps` against the backend's default
vocabulary plus the target. ``reward-service evaluate`` measures the same over HTTP; this is the
quick in-process twin the trainer prints after training.

* pointing accuracy: the map's argmax patch has some of the target object on it, over frames
  where the object covers at least :data:`PRESENT_FRACTION` of some patch;
* AUROC: patch probability against "the patch is at least :data:`POSITIVE_FRACTION` object",
  over the same frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.stats import rankdata

from ..backends.openclip import OpenCLIPBackend
from ..frames import frames_to_tensor
from ..scoring import target_maps
from ..text_features import TextFeatures
from ..vocabulary import build_vocabulary
from .data import PatchTargets

__all__ = ["POSITIVE_FRACTION", "PRESENT_FRACTION", "Quality", "auroc", "map_quality"]

PRESENT_FRACTION = 0.25
"""A frame counts for a word when the word's objects cover at least this share of one patch."""
POSITIVE_FRACTION = 0.5
"""A patch is the object's for AUROC when at least this share of its pixels is."""


@dataclass(frozen=True)
class Quality:
    """Pointing accuracy and AUROC per word and over all (frame-weighted / pooled patches)."""

    pointing: dict[str, float]
    auroc: dict[str, float]
    frames: dict[str, int]

    def summary(self) -> str:
        parts = [
            f"{w}: point {self.pointing[w]:.2f} auroc {self.auroc[w]:.2f}" for w in self.frames
        ]
        return "; ".join(parts)


def auroc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve (Mann–Whitney, ties counted half); NaN without both classes."""
    count_pos = int(positive.sum())
    count_neg = positive.size - count_pos
    if count_pos == 0 or count_neg == 0:
        return float("nan")
    ranks = rankdata(scores)
    return float(
        (ranks[positive].sum() - count_pos * (count_pos + 1) / 2) / (count_pos * count_neg)
    )


@torch.inference_mode()
def map_quality(backend: OpenCLIPBackend, targets: PatchTargets, batch: int = 64) -> Quality:
    """Pointing accuracy and AUROC of ``backend``'s maps on ``targets`` (every object word)."""
    text = TextFeatures(backend.encode_texts, backend.prompt_templates, "quality")
    frames = frames_to_tensor(targets.frames, backend.input_size)  # the service's resize
    patches = torch.cat(
        [
            backend.encode_frames(frames[i : i + batch]).patch_features
            for i in range(0, len(frames), batch)
        ]
    )  # [N, rows, cols, E]
    pointing, areas, counts = {}, {}, {}
    all_hits, all_scores, all_positive = [], [], []
    for column, word in enumerate(targets.words):
        fractions = targets.fractions[..., column].astype(np.float32)  # [N, rows, cols]
        present = fractions.reshape(len(fractions), -1).max(1) >= PRESENT_FRACTION
        if not present.any():
            continue
        vocabulary = build_vocabulary(word, backend.default_vocabulary)
        maps, _ = target_maps(
            patches[present],
            text.vocabulary_features(vocabulary),
            [vocabulary.index(word)] * int(present.sum()),
            backend.logit_scale,
        )  # [n, rows, cols]
        flat_maps, flat_fractions = (
            maps.reshape(len(maps), -1),
            fractions[present].reshape(len(maps), -1),
        )
        hits = flat_fractions[np.arange(len(maps)), flat_maps.argmax(1)] > 0
        positive = flat_fractions >= POSITIVE_FRACTION
        pointing[word], areas[word] = float(hits.mean()), auroc(flat_maps.ravel(), positive.ravel())
        counts[word] = int(present.sum())
        all_hits.append(hits)
        all_scores.append(flat_maps.ravel())
        all_positive.append(positive.ravel())
    if all_hits:
        pointing["overall"] = float(np.concatenate(all_hits).mean())
        areas["overall"] = auroc(np.concatenate(all_scores), np.concatenate(all_positive))
        counts["overall"] = sum(counts.values())
    return Quality(pointing, areas, counts)
