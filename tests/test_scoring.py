"""Scoring as pure functions: plain arrays in, maps, masks and rewards out (no model)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from reward_service.rewards.focal import focal_kernel
from reward_service.rewards.scoring import score_frames

E = 4
WORDS = ("cow", "pig", "sky", "tree")
FEATURES = {w: F.one_hot(torch.tensor(i), E).float() for i, w in enumerate(WORDS)}


def word_features(words):
    return torch.stack([FEATURES[w] for w in words])


def patches(labels: list[list[str]]) -> torch.Tensor:
    """[1, rows, cols, E] one-hot patch features naming the word each patch shows."""
    return torch.stack([torch.stack([FEATURES[w] for w in row]) for row in labels])[None]


def maps_and_masks(features, vocabulary, target, logit_scale, denoise=None):
    """score_frames for frames that all have ``target`` and one ``vocabulary``."""
    count, rows, cols = features.shape[:3]
    scored = score_frames(
        features,
        [target] * count,
        [tuple(vocabulary)] * count,
        word_features,
        logit_scale,
        focal_kernel("none", (rows, cols)),
        denoise=denoise,
    )
    return scored.maps, scored.masks


def test_scoring_maps_softmax_and_argmax_masks() -> None:
    features = patches([["cow", "pig"], ["sky", "cow"]])
    maps, masks = maps_and_masks(features, WORDS[:3], "cow", 1.0)
    # cosine 1 for the shown word, 0 for the others: softmax over 3 words with scale 1
    winner, loser = np.e / (np.e + 2), 1 / (np.e + 2)
    np.testing.assert_allclose(maps[0], [[winner, loser], [loser, winner]], rtol=1e-6)
    np.testing.assert_array_equal(masks[0], [[True, False], [False, True]])
    assert maps.dtype == np.float32


def test_scoring_maps_denoise_drops_absent_words() -> None:
    features = patches([["cow", "cow"], ["cow", "cow"]])
    plain, _ = maps_and_masks(features, WORDS, "cow", 2.0)
    denoised, _ = maps_and_masks(features, WORDS, "cow", 2.0, denoise=0.5)
    assert plain[0, 0, 0] < 0.8  # three absent words keep a share
    np.testing.assert_allclose(denoised, np.ones_like(denoised), rtol=1e-6)


def test_scoring_score_frames_each_frame_gets_its_own_vocabulary() -> None:
    features = torch.cat([patches([["cow", "sky"]]), patches([["tree", "sky"]])])
    kernel = focal_kernel("none", (1, 2))
    both = score_frames(
        features,
        ["cow", "tree"],
        [("cow", "sky"), ("tree", "sky", "pig")],
        word_features,
        100.0,
        kernel,
        argmax_mask=True,
    )
    for index in range(2):
        alone = score_frames(
            features[index : index + 1],
            [["cow", "tree"][index]],
            [[("cow", "sky"), ("tree", "sky", "pig")][index]],
            word_features,
            100.0,
            kernel,
            argmax_mask=True,
        )
        np.testing.assert_array_equal(alone.maps[0], both.maps[index])
        assert alone.rewards[0] == both.rewards[index]
    np.testing.assert_allclose(both.rewards, [0.5, 0.5], rtol=1e-6)
    np.testing.assert_array_equal(both.masks[:, 0], [[True, False], [True, False]])


def test_scoring_score_frames_binarize_and_argmax_mask_change_the_reward() -> None:
    features = patches([["cow", "pig"]])
    kernel = focal_kernel("none", (1, 2))
    args = (["cow"], [("cow", "pig")], word_features, 1.0, kernel)
    soft = score_frames(features, *args).rewards[0]
    masked = score_frames(features, *args, argmax_mask=True).rewards[0]
    binary = score_frames(features, *args, argmax_mask=True, binarize=0.5).rewards[0]
    p = np.e / (np.e + 1)
    np.testing.assert_allclose([soft, masked, binary], [0.5, p / 2, 0.5], rtol=1e-6)


def test_scoring_score_frames_refuses_mismatched_lengths() -> None:
    with pytest.raises(ValueError, match="2 frames"):
        score_frames(
            torch.cat([patches([["cow"]])] * 2),
            ["cow"],
            [("cow", "pig")],
            word_features,
            1.0,
            focal_kernel("none", (1, 1)),
        )
