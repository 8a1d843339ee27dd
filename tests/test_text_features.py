"""Text features: the prompt ensemble, the two caches behind it and the budget helpers, with a
text tower written in the test (a plain function whose outputs are known)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest
import torch

from reward_service.errors import UnknownOptionError
from reward_service.options import RewardOptions
from reward_service.text.features import TextFeatures, cache_namespace, ensemble_feature

TEMPLATES = ("a {}", "the {}", "{} here")


class CountingTower:
    """Raw embedding of a prompt: [len(prompt), number of spaces, 1], unnormalised."""

    def __init__(self) -> None:
        self.prompts: list[str] = []

    def __call__(self, texts: Sequence[str]) -> torch.Tensor:
        self.prompts.extend(texts)
        return torch.tensor([[len(t), t.count(" "), 1.0] for t in texts], dtype=torch.float32)


def expected_ensemble(word: str) -> np.ndarray:
    rows = np.array([[len(t.format(word)), t.format(word).count(" "), 1.0] for t in TEMPLATES])
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    mean = rows.mean(axis=0)
    return (mean / np.linalg.norm(mean)).astype(np.float32)


def test_text_features_ensemble_normalises_averages_renormalises() -> None:
    got = ensemble_feature(CountingTower(), TEMPLATES, "cow")
    np.testing.assert_allclose(got, expected_ensemble("cow"), rtol=1e-6)


def test_text_features_words_are_computed_once_and_budgeted(tmp_path) -> None:
    tower = CountingTower()
    text = TextFeatures(tower, TEMPLATES, "ns", cache_dir=tmp_path)
    assert text.uncached_words(["cow", "pig", "cow"]) == ["cow", "pig"]
    text.cache_word("cow")
    assert text.uncached_words(["cow", "pig"]) == ["pig"]
    features = text.vocabulary_features(["pig", "cow"])
    np.testing.assert_allclose(features[1].numpy(), expected_ensemble("cow"), rtol=1e-6)
    assert len(tower.prompts) == 2 * len(TEMPLATES)  # one ensemble per word
    # A second process with the same namespace reads the disk cache instead of recomputing.
    again = TextFeatures(CountingTower(), TEMPLATES, "ns", cache_dir=tmp_path)
    assert again.uncached_words(["cow", "pig"]) == []


def test_text_features_prompts_are_raw_embeddings() -> None:
    tower = CountingTower()
    text = TextFeatures(tower, TEMPLATES, "ns")
    assert text.uncached_prompts(["hunt a cow", "hunt a cow"]) == ["hunt a cow"]
    text.cache_prompt("hunt a cow")
    np.testing.assert_array_equal(text.prompt_features(["hunt a cow"]), [[10.0, 2.0, 1.0]])
    assert text.uncached_prompts(["hunt a cow"]) == []


def test_text_features_vocabularies_and_video_prompts() -> None:
    """The engine's text side: each target's vocabulary, the video reward's prompts."""
    text = TextFeatures(CountingTower(), TEMPLATES, "ns", default_vocabulary=("sky", "cow"))
    assert text.vocabulary("pig", RewardOptions()) == ("sky", "cow", "pig")
    assert text.vocabulary_words(["pig", "cow"], RewardOptions()) == ["sky", "cow", "pig"]
    assert text.vocabulary("cow", RewardOptions(vocabulary=("tree",))) == ("tree", "cow")
    with pytest.raises(UnknownOptionError, match="no video reward"):
        text.video_prompts("hunt a cow")  # no negatives of its own
    assert text.video_prompts(" hunt  a cow", ["a pig"]) == ["hunt a cow", "a pig"]
    video = TextFeatures(
        CountingTower(), TEMPLATES, "ns", default_vocabulary=("sky", "cow"), negative_prompts=["x"]
    )
    assert video.video_prompts("hunt a cow") == ["hunt a cow", "x"]
    steps: list[tuple[int, int]] = []
    video.warm_up(on_progress=lambda done, total: steps.append((done, total)))
    assert steps == [(0, 2), (1, 2), (2, 2)]
    assert video.uncached_words(["sky", "cow"]) == [] and video.uncached_prompts(["x"]) == []


@pytest.mark.parametrize("progress", [True, False])
def test_text_features_progress_bar_while_several_words_are_computed(capsys, progress) -> None:
    text = TextFeatures(CountingTower(), TEMPLATES, "ns", progress=progress)
    text.vocabulary_features(["cow", "pig", "sky"])
    err = capsys.readouterr().err
    assert ("text ensemble" in err) is progress
    text.vocabulary_features(["cow", "pig", "sky"])  # cached: no bar
    assert "text ensemble" not in capsys.readouterr().err


def test_text_features_namespace_separates_models_and_templates() -> None:
    base = cache_namespace("synthetic:0", "mineclip-tiny", TEMPLATES)
    assert base.startswith("synthetic-0-")
    assert cache_namespace("synthetic:1", "mineclip-tiny", TEMPLATES) != base
    assert cache_namespace("synthetic:0", "mineclip-attn", TEMPLATES) != base
    assert cache_namespace("synthetic:0", "mineclip-tiny", TEMPLATES[:2]) != base
