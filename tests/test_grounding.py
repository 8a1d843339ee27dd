"""The grounding trainer's targets and loss, and the shipped demo model's spec (issue 24 item 3),
on the committed ViZDoom fixture (``tests/data/vizdoom``, recorded by record-vizdoom)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from reward_service.backends.openclip import (
    TINY_ARCH,
    load_openclip,
    openclip_backend,
)
from reward_service.errors import CheckpointError
from reward_service.grounding.data import episode_files, load_patch_targets
from reward_service.grounding.train import dense_loss
from reward_service.labelled.words import load_words

FIXTURE = Path(__file__).parent / "data" / "vizdoom"
INPUT_SIZE = (144, 192)


def test_patch_targets_of_the_fixture_give_each_word_its_patches():
    table = load_words(FIXTURE / "words.json")
    data = load_patch_targets(episode_files(FIXTURE, "train"), table, (9, 12))
    assert data.words == ("cacodemon", "medkit")
    assert data.frames.shape == (12, 240, 320, 3) and data.fractions.shape == (12, 9, 12, 2)
    for column, scenario in enumerate(("basic", "health_gathering")):
        shown = [s == scenario for s in data.scenarios]
        assert data.fractions[shown, ..., column].max() > 0.5  # its own scenario's object
        assert data.fractions[[not s for s in shown], ..., column].max() == 0


def test_dense_loss_is_lower_when_patches_match_their_words():
    """The per-patch loss rewards the object's word on object patches and scenery elsewhere."""
    background, objects = torch.eye(4)[:2], torch.eye(4)[2:3]  # [D=2, E], [K=1, E]
    fractions = torch.zeros(1, 1, 2, 1)
    fractions[0, 0, 0, 0] = 1.0  # patch 0 is the object, patch 1 scenery
    right = torch.stack([objects[0], background[0]])[None, None]  # [1, 1, 2, E]
    wrong = torch.stack([background[0], objects[0]])[None, None]
    scale = torch.tensor(10.0)
    assert dense_loss(right, background, objects, fractions, scale) < 0.01
    assert dense_loss(wrong, background, objects, fractions, scale) > 5


def test_demo_vizdoom_loads_as_a_local_checkpoint_at_its_training_size():
    backend = openclip_backend(f"openclip:{TINY_ARCH}", "demo:vizdoom")
    assert backend.input_size == INPUT_SIZE  # from its provenance, no flag needed
    assert backend.grid == (9, 12)
    assert backend.info.weights == "unverified"  # a local file, never "official"
    assert backend.info.source == "demo:vizdoom"
    synthetic = load_openclip(TINY_ARCH, "synthetic:0").model.state_dict()
    trained = backend.model.state_dict()
    assert not torch.equal(trained["visual.conv1.weight"], synthetic["visual.conv1.weight"])


def test_an_unknown_demo_checkpoint_is_a_clear_error():
    with pytest.raises(CheckpointError, match="demo:vizdoom"):
        load_openclip(TINY_ARCH, "demo:minecraft")


def test_colour_jitter_off_draws_nothing_so_older_seeds_replay():
    import numpy as np

    from reward_service.grounding.train import _jitter_gains

    rng, twin = np.random.default_rng(0), np.random.default_rng(0)
    assert _jitter_gains(rng, 4, 0.0) is None
    assert rng.random() == twin.random()  # no draw was spent on jitter


def test_colour_jitter_scales_each_frame_within_its_bounds():
    import numpy as np

    from reward_service.grounding.train import _jitter_gains

    gains = _jitter_gains(np.random.default_rng(1), 512, 0.3)
    assert gains is not None and gains.shape == (512, 3)
    assert gains.min() >= 0.7 * 0.85 and gains.max() <= 1.3 * 1.15
    assert gains.std() > 0.1  # frames differ
    assert np.abs(gains[:, 0] - gains[:, 1]).max() > 0.05  # channels differ: a colour shift


def test_colour_jitter_reaches_the_image_tower():
    """The drawn gains change the patch features the loss sees (and no gains change nothing)."""
    import dataclasses

    import numpy as np

    from reward_service.backends.openclip import OpenCLIPBackend
    from reward_service.frames import frames_to_tensor
    from reward_service.grounding.train import _image_features

    table = load_words(FIXTURE / "words.json")
    data = load_patch_targets(episode_files(FIXTURE, "train"), table, (9, 12))
    data = dataclasses.replace(data, frames=frames_to_tensor(data.frames, INPUT_SIZE).numpy())
    loaded = load_openclip(TINY_ARCH, "synthetic:0")
    backend = OpenCLIPBackend(loaded, "cpu", "float32", INPUT_SIZE)
    indices, flip = np.arange(2), np.zeros(2, bool)
    with torch.no_grad():
        _, plain = _image_features(loaded.model, backend, data, indices, flip)
        _, same = _image_features(loaded.model, backend, data, indices, flip, np.ones((2, 3)))
        dim = np.full((2, 3), 0.6)
        _, darker = _image_features(loaded.model, backend, data, indices, flip, dim)
    torch.testing.assert_close(same, plain)
    assert (darker - plain).abs().max() > 1e-3
