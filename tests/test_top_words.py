"""Top competing words per patch (``top_words``): read from the softmax that makes the map.

Pure scoring on plain arrays, checked against :func:`score_vocabulary` computed separately on
the same features; and the option's bound, defined once in :mod:`reward_service.options`.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from reward_service.errors import InvalidInputError
from reward_service.options import MAX_TOP_WORDS, check_top_words
from reward_service.rewards.confidence import score_vocabulary
from reward_service.rewards.focal import focal_kernel
from reward_service.rewards.scoring import score_frames

E = 8
WORDS = ("cow", "pig", "sheep", "sky", "tree", "water", "sand")
GRID = (3, 4)
SCALE = 12.0


def word_features(words) -> torch.Tensor:  # type: ignore[no-untyped-def]
    generator = torch.Generator().manual_seed(1)
    table = F.normalize(torch.randn(len(WORDS), E, generator=generator), dim=-1)
    return table[[WORDS.index(w) for w in words]]


def patch_features(count: int, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return F.normalize(torch.randn(count, *GRID, E, generator=generator), dim=-1)  # [n, 3, 4, E]


def scored(features, targets, vocabularies, top_words, denoise=None):  # type: ignore[no-untyped-def]
    return score_frames(
        features,
        targets,
        vocabularies,
        word_features,
        SCALE,
        focal_kernel("gaussian", GRID),
        denoise=denoise,
        top_words=top_words,
    )


@pytest.mark.parametrize("denoise", [None, 0.3])
def test_top_words_are_the_softmax_most_likely_words_in_order(denoise: float | None) -> None:
    vocabulary = WORDS[:6]
    features = patch_features(2)
    result = scored(features, ["cow", "cow"], [vocabulary, vocabulary], 3, denoise)
    probs = score_vocabulary(features, word_features(vocabulary), SCALE, denoise=denoise).probs
    assert result.top_words is not None and len(result.top_words) == 2
    target_was_first = 0
    for frame, top in enumerate(result.top_words):
        assert top.indices.shape == top.probs.shape == (*GRID, 3)
        assert top.indices.dtype == np.uint16 and top.probs.dtype == np.float32
        assert list(top.words) == [w for w in vocabulary if w in top.words]  # vocabulary order
        for row in range(GRID[0]):
            for col in range(GRID[1]):
                patch = probs[frame, row, col].numpy()
                expected = np.argsort(-patch)[:3]
                names = [top.words[i] for i in top.indices[row, col]]
                assert names == [vocabulary[i] for i in expected]
                np.testing.assert_allclose(top.probs[row, col], patch[expected], atol=1e-6)
                assert np.all(np.diff(top.probs[row, col]) <= 0)
                assert top.probs[row, col].sum() <= 1.0 + 1e-6
                if names[0] == "cow":  # the target wins here: its map is the top probability
                    target_was_first += 1
                    assert result.maps[frame, row, col] == pytest.approx(top.probs[row, col, 0])
        assert set(top.indices.ravel()) == set(range(len(top.words)))  # no unused word sent
    assert target_was_first > 0  # the case above was exercised


def test_top_words_each_frame_against_its_own_vocabulary() -> None:
    """Frames of one batch with different vocabularies get their own words, the same as when
    scored alone (a frame's result never depends on its batch)."""
    features = patch_features(2, seed=3)
    vocabularies = [WORDS[:3], (*WORDS[3:], "sheep")]
    both = scored(features, ["cow", "sheep"], vocabularies, 2)
    assert both.top_words is not None
    for frame in range(2):
        alone = scored(
            features[frame : frame + 1], [("cow", "sheep")[frame]], [vocabularies[frame]], 2
        )
        assert alone.top_words is not None
        assert both.top_words[frame].words == alone.top_words[0].words
        assert set(both.top_words[frame].words) <= set(vocabularies[frame])
        np.testing.assert_array_equal(both.top_words[frame].indices, alone.top_words[0].indices)
        np.testing.assert_array_equal(both.top_words[frame].probs, alone.top_words[0].probs)


def test_top_words_more_than_the_vocabulary_gives_every_word_and_zero_gives_none() -> None:
    features = patch_features(1)
    every = scored(features, ["cow"], [WORDS[:2]], MAX_TOP_WORDS)
    assert every.top_words is not None
    assert every.top_words[0].probs.shape == (*GRID, 2)
    np.testing.assert_allclose(every.top_words[0].probs.sum(axis=-1), 1.0, atol=1e-6)
    assert scored(features, ["cow"], [WORDS[:2]], 0).top_words is None


@pytest.mark.parametrize("bad", [-1, MAX_TOP_WORDS + 1, 2.0, True, "3", None])
def test_top_words_bound_is_checked(bad: object) -> None:
    with pytest.raises(
        InvalidInputError, match=f"top_words must be an integer in \\[0, {MAX_TOP_WORDS}\\]"
    ):
        check_top_words(bad)
    assert check_top_words(MAX_TOP_WORDS) == MAX_TOP_WORDS
