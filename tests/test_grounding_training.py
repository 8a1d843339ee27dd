"""Real runs of the grounding trainer (issue 24 items 3 and 5): the same seed trains the same
model and measures the same metrics, another seed does not, and the float16 file that
``save_checkpoint`` writes serves maps within its documented 1e-3 of the float32 model's.

The runs are a few steps on the committed ViZDoom fixture (``tests/data/vizdoom``) at a small
input size: what is checked is that the run is a function of its seed, not that it learns
(``tests/test_grounding_lift.py`` checks that).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from reward_service.backends.openclip import (
    TINY_ARCH,
    LoadedOpenCLIP,
    OpenCLIPBackend,
    openclip_backend,
)
from reward_service.engine import RewardEngine
from reward_service.grounding.config import TrainConfig
from reward_service.grounding.data import episode_files, load_patch_targets
from reward_service.grounding.quality import map_quality
from reward_service.grounding.train import TrainResult, save_checkpoint, train
from reward_service.labelled.episodes import load_labelled
from reward_service.labelled.words import load_words

pytestmark = pytest.mark.slow  # three training runs and their measurements: about ten seconds

FIXTURE = Path(__file__).parent / "data" / "vizdoom"
INPUT_SIZE = (48, 64)  # a 3×4 grid: enough patches for the metrics, cheap steps
FP16_MAP_TOLERANCE = 1e-3  # save_checkpoint's docstring


def short_config(seed: int) -> TrainConfig:
    return TrainConfig(
        episodes=str(FIXTURE), seed=seed, input_size=INPUT_SIZE, steps=6, batch=4,
        templates_per_step=2, minutes=30.0,
    )  # fmt: skip


@pytest.fixture(scope="module")
def runs() -> dict[str, TrainResult]:
    """Two runs of seed 0 and one of seed 1."""
    table = load_words(FIXTURE / "words.json")
    return {
        name: train(short_config(seed), table, progress=False)
        for name, seed in (("first", 0), ("again", 0), ("other", 1))
    }


def served(model: torch.nn.Module) -> OpenCLIPBackend:
    """The service's backend around an in-memory model, at the runs' input size."""
    loaded = LoadedOpenCLIP(model, TINY_ARCH, "unverified", "in-memory", "in-memory")
    return OpenCLIPBackend(loaded, "cpu", "float32", INPUT_SIZE)


def held_out_metrics(result: TrainResult) -> dict[str, dict]:
    backend = served(result.model)
    data = load_patch_targets(
        episode_files(FIXTURE, "held_out"),
        load_words(FIXTURE / "words.json"),
        backend.grid,
        words=result.words,
    )
    return map_quality(backend, data).by_word


def weights(result: TrainResult) -> dict[str, torch.Tensor]:
    return {k: v for k, v in result.model.state_dict().items() if v.is_floating_point()}


def max_weight_difference(a: TrainResult, b: TrainResult) -> float:
    first, second = weights(a), weights(b)
    assert first.keys() == second.keys()
    return max(float((first[k] - second[k]).abs().max()) for k in first)


def test_the_same_seed_trains_the_same_weights_and_metrics(runs: dict[str, TrainResult]):
    first, again = runs["first"], runs["again"]
    assert first.steps_done == again.steps_done == 6  # the step budget, not the clock
    assert max_weight_difference(first, again) <= 1e-6
    assert first.final_losses == pytest.approx(again.final_losses, rel=1e-6)
    metrics, repeated = held_out_metrics(first), held_out_metrics(again)
    assert metrics.keys() == repeated.keys() and "overall" in metrics
    for word, values in metrics.items():
        for name in ("pointing", "auroc", "iou", "spearman"):
            expected = pytest.approx(values[name], abs=1e-6, nan_ok=True)  # NaN: one class
            assert repeated[word][name] == expected, (word, name)


def test_another_seed_trains_another_model(runs: dict[str, TrainResult]):
    first, other = runs["first"], runs["other"]
    assert max_weight_difference(first, other) > 1e-2  # other initial weights and batches
    assert first.final_losses != pytest.approx(other.final_losses, rel=1e-3)


def test_the_float16_checkpoint_serves_maps_within_1e3_of_the_float32_model(
    runs: dict[str, TrainResult], tmp_path: Path
):
    """The file ``reward-service train-grounding`` writes (float16), loaded the way ``serve
    --checkpoint FILE`` loads it, against the float32 model that was trained, on the served
    path (resize, prompt ensemble, vocabulary softmax) for each trained word."""
    model = runs["first"].model
    path = tmp_path / "model.pt"
    save_checkpoint(model, path)
    stored = torch.load(path, weights_only=True)
    assert {v.dtype for v in stored.values() if v.is_floating_point()} == {torch.float16}
    full = RewardEngine(served(model))
    half = RewardEngine(
        openclip_backend(f"openclip:{TINY_ARCH}", str(path), input_size="48x64", dtype="float32")
    )
    frames = np.concatenate(
        [load_labelled(p).frames for p in episode_files(FIXTURE, "held_out")]
    )  # uint8 [12, 240, 320, 3]
    for word in runs["first"].words:
        expected = full.rewards(frames, targets=word).maps
        got = half.rewards(frames, targets=word).maps
        assert np.abs(got - expected).max() <= FP16_MAP_TOLERANCE, word
        assert np.abs(expected - expected.mean()).max() > 10 * FP16_MAP_TOLERANCE  # not flat
