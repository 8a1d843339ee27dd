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
