"""``reward_service.evaluation.metrics`` on hand-made maps and masks: a perfect map scores 1.0,
a map that ignores the frame scores the fixed prior, and a shuffled map scores chance."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from reward_service.evaluation.evaluate import Items, baseline_maps, score_all
from reward_service.evaluation.metrics import (
    auroc,
    best_iou,
    pointing_hits,
    rankdata,
    scores,
    spearman,
)
from reward_service.labelled.episodes import patch_fractions
from reward_service.rewards.focal import focal_kernel

GRID = (15, 20)
KERNEL = focal_kernel("gaussian", GRID)


def box_truth(n: int, seed: int = 0, empty_every: int = 5) -> np.ndarray:
    """float [n, 15, 20] patch fractions of random boxes on 240×320 frames; every
    ``empty_every``-th frame shows no object (negatives only)."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((n, *GRID), dtype=np.float32)
    for i in range(n):
        if i % empty_every == empty_every - 1:
            continue
        height, width = rng.integers(8, 90), rng.integers(8, 120)
        top, left = rng.integers(0, 240 - height), rng.integers(0, 320 - width)
        mask = np.zeros((240, 320), dtype=bool)
        mask[top : top + height, left : left + width] = True
        truth[i] = patch_fractions(mask, GRID)
    return truth


def test_rankdata_averages_ties():
    values = np.array([3.0, 1.0, 3.0, 2.0, 3.0])
    assert rankdata(values).tolist() == [4.0, 1.0, 4.0, 2.0, 4.0]


def test_auroc_equals_the_pairwise_count_with_ties_half():
    rng = np.random.default_rng(0)
    scores_ = rng.integers(0, 4, 60).astype(float)  # many ties
    positive = rng.random(60) < 0.4
    pairs = [
        1.0 if p > q else 0.5 if p == q else 0.0
        for p, q in itertools.product(scores_[positive], scores_[~positive])
    ]
    assert auroc(scores_, positive) == pytest.approx(np.mean(pairs), abs=1e-12)
    assert np.isnan(auroc(scores_, np.zeros(60, bool)))


def test_spearman_is_pearson_on_average_ranks():
    a = np.array([1.0, 2.0, 2.0, 5.0, 7.0, 7.0, 9.0])
    b = np.array([2.0, 1.0, 4.0, 4.0, 3.0, 8.0, 9.0])
    expected = np.corrcoef(rankdata(a), rankdata(b))[0, 1]
    assert spearman(a, b) == pytest.approx(expected, abs=1e-12)
    assert spearman(a, np.exp(a)) == pytest.approx(1.0) and spearman(a, -a) == pytest.approx(-1.0)
    assert np.isnan(spearman(a, np.ones_like(a)))


def test_best_iou_keeps_whole_ties_at_a_threshold():
    scores_ = np.array([0.9, 0.5, 0.5, 0.1])
    positive = np.array([True, True, False, False])
    # >= 0.9 keeps 1 of 2 positives (IoU 0.5); >= 0.5 keeps both and one negative (2/3)
    assert best_iou(scores_, positive) == (pytest.approx(2 / 3), 0.5)


def test_a_perfect_map_scores_one_on_every_metric():
    truth = box_truth(60)
    result = scores(truth, truth, None, KERNEL, positive_fraction=0.25)
    assert result["visible"] == 48 and result["items"] == 60
    for metric in ("pointing", "auroc", "iou", "spearman"):
        assert result[metric] == pytest.approx(1.0), metric


def test_a_map_that_ignores_the_frame_scores_the_fixed_prior():
    truth = box_truth(80, seed=1)
    prior = (truth > 0).mean(axis=0)  # how often each patch is on the object
    items = Items(words=["box"] * 80, scenarios=["s"] * 80, fractions=list(truth))
    items.maps["model"] = [prior] * 80  # the same map whatever the frame shows
    items.rewards["model"] = [float((prior * KERNEL).mean())] * 80
    baseline_maps(items, {("s", "box"): prior}, GRID)
    result = score_all(items, KERNEL, 0.25)["overall"]
    for metric in ("pointing", "auroc", "iou"):
        assert result["model"][metric] == pytest.approx(result["prior"][metric]), metric
    # the prior's pointing is how often its most frequent patch is on the object
    row, col = np.unravel_index(prior.argmax(), GRID)
    visible = truth.reshape(80, -1).max(axis=1) > 0
    assert result["prior"]["pointing"] == pytest.approx((truth[visible, row, col] > 0).mean())
    assert result["prior"]["pointing"] > 0  # it is not chance: boxes are large
    assert result["model"]["spearman"] is None  # a constant reward ranks nothing


def test_a_shuffled_map_scores_chance():
    truth = box_truth(200, seed=2)
    rng = np.random.default_rng(3)
    flat = truth.reshape(200, -1)
    shuffled = rng.permuted(flat, axis=1).reshape(truth.shape)
    result = scores(shuffled, truth, None, KERNEL, positive_fraction=0.25)
    visible = flat.max(axis=1) > 0
    area_share = (flat[visible] > 0).mean()  # chance of a random patch landing on the object
    assert result["pointing"] == pytest.approx(area_share, abs=0.06)
    assert result["auroc"] == pytest.approx(0.5, abs=0.03)
    perfect = scores(truth, truth, None, KERNEL)
    assert result["iou"] < 0.5 * perfect["iou"]
    # a patch shuffle keeps each map's total, hence (mostly) its focal reward: the rewards of
    # maps shuffled across frames are the ones that rank like chance
    across = scores(truth[rng.permutation(200)], truth, None, KERNEL)
    assert abs(across["spearman"]) < 0.15


def test_pointing_takes_the_argmax_patch():
    truth = np.zeros((2, 2, 3))
    truth[0, 1, 2] = 0.1
    truth[1, 0, 0] = 1.0
    maps = np.zeros((2, 2, 3))
    maps[0, 1, 2] = 0.9  # on the object
    maps[1, 1, 1] = 0.9  # off it
    assert pointing_hits(maps, truth).tolist() == [True, False]
