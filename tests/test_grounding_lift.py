"""A short training run lifts pointing accuracy on held-out maps clearly above the same
architecture's synthetic weights (issue 24 item 5), from a plain clone: the test records its own
small labelled set with ``record-vizdoom`` (deterministic by seed: seconds), trains in process
for a fixed number of steps (a step budget, not a time budget: about a minute on an idle 2-core
machine) and measures pointing in process on held-out *scenarios* (other maps than training's)
on the service's own path (:func:`reward_service.grounding.quality.map_quality`).

What is asserted is below what the training seeds tried when this test was written reached
(their numbers are in the commits that added and tuned it): pointing at least
:data:`MIN_RATIO` times the synthetic weights' and :data:`MIN_GAIN` above it, and the patch
AUROC above :data:`MIN_AUROC`.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from reward_service.backends.openclip import TINY_ARCH, OpenCLIPBackend, load_openclip
from reward_service.grounding.config import TrainConfig
from reward_service.grounding.data import episode_files, load_patch_targets
from reward_service.grounding.quality import map_quality
from reward_service.grounding.train import train
from reward_service.labelled.record import RecordJob, record
from reward_service.labelled.words import load_words

pytestmark = pytest.mark.slow  # ViZDoom games and a minute of training

SCENARIOS = ("health_gathering", "health_gathering_supreme")
"""Medkits: trained on the first (a train scenario), measured on the second (held out: another
map, other medkit sprites, poison vials beside them)."""
RECORDING_SEED = 1
SEED = 0
STEPS = 300
INPUT_SIZE = (144, 192)  # the demo model's: a 9×12 grid
MIN_RATIO = 1.6
MIN_GAIN = 0.25
MIN_AUROC = 0.9


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lift-recording")
    job = RecordJob(
        out, scenarios=SCENARIOS, episodes=2, frames_per_episode=40, seed=RECORDING_SEED
    )
    record(job, progress=False)
    return out


def held_out_quality(model, recording: Path, words: tuple[str, ...]) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Overall pointing and AUROC of ``model`` (``None``: ``synthetic:<SEED>``) on the
    held-out split."""
    loaded = load_openclip(TINY_ARCH, f"synthetic:{SEED}")
    if model is not None:
        loaded.model.load_state_dict(model.state_dict())
    backend = OpenCLIPBackend(loaded, "cpu", "float32", INPUT_SIZE)
    data = load_patch_targets(
        episode_files(recording, "held_out"), load_words(None), backend.grid, words=words
    )
    quality = map_quality(backend, data)
    return {name: round(quality.metric(name), 3) for name in ("pointing", "auroc")}


def test_a_short_training_run_points_clearly_above_synthetic_weights(recording: Path):
    config = TrainConfig(
        episodes=str(recording), seed=SEED, input_size=INPUT_SIZE, steps=STEPS, batch=8,
        lr=3e-3, minutes=60.0,  # a cap far above the step budget: the run is steps
    )  # fmt: skip
    result = train(config, load_words(None), progress=False)
    assert result.steps_done == STEPS
    assert result.words == ("medkit",)
    trained = held_out_quality(result.model, recording, result.words)
    synthetic = held_out_quality(None, recording, result.words)
    lift = f"trained {trained}, synthetic {synthetic}"
    assert trained["pointing"] >= MIN_RATIO * synthetic["pointing"], lift
    assert trained["pointing"] >= synthetic["pointing"] + MIN_GAIN, lift
    assert trained["auroc"] >= MIN_AUROC > synthetic["auroc"], lift
