"""The measures of map quality, pure numpy (no torch, no HTTP), for one set of scored items.

An *item* is one frame asked about one object word. Its ground truth is the patch-fraction map
(:func:`reward_service.labelled.episodes.patch_fractions`, float [rows, cols] in [0, 1]); a map
under test is float [rows, cols] of target probabilities on the same grid.

* pointing accuracy — over items where the object is visible: the map's argmax patch has a
  fraction > 0 (a tie for the maximum goes to the first patch in row-major order, as
  ``np.argmax``);
* patch AUROC — every patch of every item is one sample, positive when its fraction is at least
  ``positive_fraction`` (items without the object contribute negatives only); ties count half
  (the Mann–Whitney statistic on average ranks);
* best IoU — the patches a single threshold keeps, pooled over items, against the positive
  patches, at the threshold that maximises it (a dataset-level threshold, not one per frame);
* focal Spearman — the rank correlation (average ranks for ties) between the focal reward the
  map gives and the focal reward of the ground-truth map itself, the oracle, over items.

Example:
    >>> truth = np.zeros((1, 2, 2)); truth[0, 0, 1] = 1.0
    >>> scores(truth, truth, None, np.ones((2, 2)))["pointing"]
    1.0
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..rewards.focal import focal_rewards

__all__ = [
    "METRICS",
    "auroc",
    "best_iou",
    "pointing_hits",
    "rankdata",
    "scores",
    "spearman",
]

METRICS = ("pointing", "auroc", "iou", "spearman")
"""The report's metrics, in its order."""


def rankdata(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n of a 1-d array, ties given the mean of the ranks they span (float64 [n]).

    Example:
        >>> rankdata(np.array([10.0, 30.0, 20.0, 20.0])).tolist()
        [1.0, 4.0, 2.5, 2.5]
    """
    values = np.asarray(values, dtype=np.float64).ravel()
    order = np.argsort(values, kind="mergesort")
    ordered = values[order]
    starts = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]])  # first index of each run
    ends = np.r_[starts[1:], len(values)]
    mean_rank = (starts + ends + 1) / 2.0  # ranks start + 1 .. end, averaged
    ranks = np.empty(len(values), dtype=np.float64)
    ranks[order] = np.repeat(mean_rank, ends - starts)
    return ranks


def auroc(scores_: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``scores_`` for the bool labels ``positive`` (same shape):
    the chance that a random positive outscores a random negative, ties counting half. NaN when
    either class is empty.

    Example:
        >>> auroc(np.array([0.1, 0.4, 0.4, 0.9]), np.array([False, False, True, True]))
        0.875
    """
    scores_ = np.asarray(scores_, dtype=np.float64).ravel()
    positive = np.asarray(positive, dtype=bool).ravel()
    n_pos = int(positive.sum())
    n_neg = positive.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return math.nan
    rank_sum = rankdata(scores_)[positive].sum()
    return float((rank_sum - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of two 1-d arrays (Pearson on average ranks); NaN when
    either is constant or has fewer than 2 values.

    Example:
        >>> spearman(np.array([1.0, 2.0, 3.0]), np.array([10.0, 30.0, 20.0]))
        0.5
    """
    a, b = np.asarray(a, dtype=np.float64).ravel(), np.asarray(b, dtype=np.float64).ravel()
    if a.size != b.size:
        raise ValueError(f"spearman needs equal lengths, got {a.size} and {b.size}")
    if a.size < 2:
        return math.nan
    ra, rb = rankdata(a), rankdata(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denominator = math.sqrt(float((ra * ra).sum() * (rb * rb).sum()))
    return float((ra * rb).sum() / denominator) if denominator > 0 else math.nan


def pointing_hits(maps: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """bool [N]: whether each map's argmax patch lies on the object (fraction > 0).

    Args:
        maps: float [N, rows, cols]; fractions: float [N, rows, cols].
    """
    flat_maps = np.asarray(maps).reshape(len(maps), -1)
    flat_truth = np.asarray(fractions).reshape(len(fractions), -1)
    best = flat_maps.argmax(axis=1)  # [N]
    return flat_truth[np.arange(len(best)), best] > 0


def best_iou(scores_: np.ndarray, positive: np.ndarray) -> tuple[float, float]:
    """The largest IoU between ``scores_ >= t`` and ``positive`` over thresholds ``t`` (every
    distinct score), pooled over all samples, and that threshold. (NaN, NaN) with no positive.

    Example:
        >>> best_iou(np.array([0.9, 0.8, 0.1]), np.array([True, False, False]))
        (1.0, 0.9)
    """
    scores_ = np.asarray(scores_, dtype=np.float64).ravel()
    positive = np.asarray(positive, dtype=bool).ravel()
    n_pos = int(positive.sum())
    if n_pos == 0:
        return math.nan, math.nan
    order = np.argsort(-scores_, kind="mergesort")
    ordered, hits = scores_[order], positive[order]
    true_pos = np.cumsum(hits)  # [n] kept positives when the top k are kept
    false_pos = np.cumsum(~hits)
    last_of_value = np.r_[ordered[1:] != ordered[:-1], True]  # a threshold keeps whole ties
    iou = true_pos / (n_pos + false_pos)
    iou = np.where(last_of_value, iou, -1.0)
    best = int(iou.argmax())
    return float(iou[best]), float(ordered[best])


def scores(
    maps: np.ndarray,
    fractions: np.ndarray,
    rewards: np.ndarray | None,
    kernel: np.ndarray,
    positive_fraction: float = 0.25,
) -> dict[str, Any]:
    """Every metric for N items.

    Args:
        maps: float [N, rows, cols] the map under test.
        fractions: float [N, rows, cols] ground-truth patch fractions.
        rewards: float [N] the focal rewards that came with the maps (the served ones), or
            None to compute them from ``maps`` with ``kernel`` (baselines).
        kernel: float [rows, cols] the focal kernel (the oracle's, and the baselines').
        positive_fraction: a patch is positive when at least this fraction of it is object.

    Returns:
        ``{"pointing", "auroc", "iou", "iou_threshold", "spearman", "items", "visible"}``;
        a metric with nothing to measure (no visible object, a constant reward) is NaN.
    """
    maps = np.asarray(maps, dtype=np.float64)
    fractions = np.asarray(fractions, dtype=np.float64)
    if maps.shape != fractions.shape:
        raise ValueError(f"maps {list(maps.shape)} and truth {list(fractions.shape)} differ")
    visible = fractions.reshape(len(fractions), -1).max(axis=1) > 0  # [N]
    hits = pointing_hits(maps[visible], fractions[visible])
    positive = fractions >= positive_fraction
    iou, threshold = best_iou(maps, positive)
    if rewards is None:
        rewards = focal_rewards(maps, kernel)
    oracle = focal_rewards(fractions, kernel)
    return {
        "pointing": float(hits.mean()) if hits.size else math.nan,
        "auroc": auroc(maps, positive),
        "iou": iou,
        "iou_threshold": threshold,
        "spearman": spearman(np.asarray(rewards), oracle),
        "items": len(maps),
        "visible": int(visible.sum()),
    }
