"""Map quality measured in process, on the service's own path (the trainer's log and tests).

The maps come from what ``reward-service serve`` runs: :meth:`OpenCLIPBackend.encode_frames`
(after the service's resize), the prompt ensemble of
:class:`~reward_service.text.features.TextFeatures` over the backend's templates, and
:func:`~reward_service.rewards.scoring.score_frames` against the backend's default vocabulary
plus the target. The items and metrics are ``reward-service evaluate``'s (every frame of an
episode that shows the word, :func:`reward_service.evaluation.metrics.scores`); ``evaluate``
measures the same over HTTP and is the reference, this is its quick in-process twin.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..backends.openclip import OpenCLIPBackend
from ..evaluation.metrics import scores
from ..frames import frames_to_tensor
from ..rewards.focal import focal_kernel
from ..rewards.scoring import score_frames
from ..text.features import TextFeatures
from ..text.vocabulary import build_vocabulary
from .data import PatchTargets

__all__ = ["POSITIVE_FRACTION", "Quality", "map_quality"]

POSITIVE_FRACTION = 0.25
"""A patch is the object's for AUROC and IoU at this share of object pixels (evaluate's
default)."""


@dataclass(frozen=True)
class Quality:
    """:func:`~reward_service.evaluation.metrics.scores` per word and ``overall``."""

    by_word: dict[str, dict[str, Any]]

    def metric(self, name: str, word: str = "overall") -> float:
        return float(self.by_word[word][name])

    def summary(self) -> str:
        return "; ".join(
            f"{w}: point {m['pointing']:.2f} auroc {m['auroc']:.2f} ({m['visible']} visible)"
            for w, m in self.by_word.items()
        )


@torch.inference_mode()
def map_quality(backend: OpenCLIPBackend, targets: PatchTargets) -> Quality:
    """Pointing, AUROC, IoU and focal Spearman of ``backend``'s maps on ``targets`` (frames
    encoded in calls of the backend's ``max_batch_frames``, as the engine makes them)."""
    batch = backend.max_batch_frames
    text = TextFeatures(backend.encode_texts, backend.prompt_templates, "quality")
    frames = frames_to_tensor(targets.frames, backend.input_size)  # the service's resize
    patches = torch.cat(
        [
            backend.encode_frames(frames[i : i + batch]).patch_features
            for i in range(0, len(frames), batch)
        ]
    )  # [N, rows, cols, E]
    kernel = focal_kernel("gaussian", backend.grid)
    all_maps, all_fractions, out = [], [], {}
    for column, word in enumerate(targets.words):
        fractions = targets.fractions[..., column].astype(np.float32)  # [N, rows, cols]
        shown = np.unique(targets.episodes[fractions.reshape(len(fractions), -1).max(1) > 0])
        items = np.isin(targets.episodes, shown)  # every frame of an episode showing the word
        if not items.any():
            continue
        vocabulary = build_vocabulary(word, backend.default_vocabulary)
        shown_items = int(items.sum())
        maps = score_frames(
            patches[torch.from_numpy(items)],
            [word] * shown_items,
            [vocabulary] * shown_items,
            text.vocabulary_features,
            backend.logit_scale,
            kernel,
        ).maps  # [n, rows, cols]
        out[word] = scores(maps, fractions[items], None, kernel, POSITIVE_FRACTION)
        all_maps.append(maps)
        all_fractions.append(fractions[items])
    if all_maps:
        out["overall"] = scores(
            np.concatenate(all_maps), np.concatenate(all_fractions), None, kernel, POSITIVE_FRACTION
        )
    return Quality(out)
