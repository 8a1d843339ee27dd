"""Labelled episodes without ViZDoom: the committed fixture (``tests/data/vizdoom``, recorded by
``reward-service record-vizdoom``), the word table, and masks laid over the patch grid."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from reward_service.errors import InvalidInputError
from reward_service.frames import resize_uint8
from reward_service.labelled.episodes import (
    PATCH_PIXELS,
    find_labelled,
    load_labelled,
    patch_fractions,
)
from reward_service.labelled.words import load_words
from reward_service.tools.relabel import find_episodes, read_episode

from .labelled_checks import checked_objects, episode_disagreements, mutations

FIXTURE = Path(__file__).parent / "data" / "vizdoom"


def reference_fractions(mask: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """Brute force: blow every pixel up into rows×cols sub-pixels, so that each patch is a
    whole block of H×W sub-pixels, and average the blocks."""
    rows, cols = grid
    height, width = mask.shape
    fine = np.repeat(np.repeat(mask.astype(np.float64), rows, axis=0), cols, axis=1)
    return fine.reshape(rows, height, cols, width).mean(axis=(1, 3))


@pytest.mark.parametrize("grid", [(15, 20), (10, 16), (7, 9), (11, 13)])
def test_patch_fractions_equal_the_brute_force_area_shares(grid):
    rng = np.random.default_rng(1)
    mask = np.zeros((240, 320), dtype=bool)
    mask[40:131, 57:250] = True  # a box straddling patch boundaries
    mask &= rng.random(mask.shape) < 0.7
    fractions = patch_fractions(mask, grid)
    assert fractions.shape == grid and fractions.dtype == np.float32
    np.testing.assert_allclose(fractions, reference_fractions(mask, grid), atol=1e-6)
    patch_area = (240 / grid[0]) * (320 / grid[1])
    assert fractions.sum() * patch_area == pytest.approx(mask.sum(), rel=1e-6)


def test_patch_fractions_mark_the_patch_the_service_sees_the_object_in():
    """A bright square drawn on a 240×320 frame: after the service's resize to a 10×16 grid's
    160×256 input, the 16-pixel patches that hold the square are those patch_fractions marks."""
    frame = np.zeros((240, 320, 3), dtype=np.uint8)
    frame[50:98, 100:160] = 255  # rows 50-97, cols 100-159 of the frame
    mask = frame[..., 0] > 0
    fractions = patch_fractions(mask, (10, 16))
    resized = resize_uint8(frame, (10 * PATCH_PIXELS, 16 * PATCH_PIXELS))[..., 0] / 255.0
    seen = resized.reshape(10, PATCH_PIXELS, 16, PATCH_PIXELS).mean(axis=(1, 3))
    np.testing.assert_allclose(fractions, seen, atol=0.08)  # bilinear blurs the edges only
    assert fractions[2:4, 5:8].min() > 0.9 and fractions[0].max() == 0.0


def test_patch_fractions_refuses_a_frame_shaped_mask():
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        patch_fractions(np.zeros((240, 320, 3), bool), (15, 20))


def test_word_table_maps_classes_to_typed_words_and_aliases():
    table = load_words()
    assert table.word("Cacodemon") == "cacodemon"
    assert table.classes_for("Monster") == ("Cacodemon",)
    assert table.classes_for("medkit") == ("Medikit", "CustomMedikit")
    assert table.word("GreenArmor") == "armor" and table.word("Zombieman") == "zombie"
    assert table.word("DoomPlayer") is None and table.word("Blood") is None
    with pytest.raises(InvalidInputError, match=r"no object 'unicorn' .*cacodemon"):
        table.check_word("unicorn")


def test_fixture_episodes_read_with_masks_that_agree_with_vizdooms_boxes():
    paths = find_labelled(FIXTURE)
    assert [p.relative_to(FIXTURE).as_posix() for p in paths] == [
        "held_out/health_gathering_supreme-0-0.npz",
        "held_out/rocket_basic-0-0.npz",
        "train/basic-0-0.npz",
        "train/health_gathering-0-0.npz",
    ]
    table = load_words(FIXTURE / "words.json")
    for path in paths:
        episode = load_labelled(path)
        assert episode.frames.shape[1:] == (240, 320, 3) and episode.labels.shape[1:] == (240, 320)
        assert episode.meta["split"] == path.parent.name
        assert checked_objects(episode.objects) > 0
        assert episode_disagreements(episode.labels, episode.objects) == []
        word = {"basic": "cacodemon", "rocket_basic": "cacodemon"}.get(
            episode.meta["scenario"], "medkit"
        )
        visible = [
            episode.mask(t, table.classes_for(word)).any() for t in range(len(episode.frames))
        ]
        assert 0 < sum(visible) <= len(visible)


def test_alignment_check_fails_on_transposed_flipped_or_offset_masks():
    """The check above is not vacuous: every mistake a recorder could make fails it."""
    episode = load_labelled(FIXTURE / "train" / "basic-0-0.npz")
    for name, labels in mutations(episode.labels).items():
        assert episode_disagreements(labels, episode.objects), name


def test_inspect_and_relabel_read_a_labelled_episode_as_its_frames():
    path = FIXTURE / "train" / "basic-0-0.npz"
    assert find_episodes([FIXTURE / "train"]) == sorted((FIXTURE / "train").glob("*.npz"))
    np.testing.assert_array_equal(read_episode(path), load_labelled(path).frames)


def test_load_labelled_names_what_a_plain_npz_lacks(tmp_path):
    np.savez(tmp_path / "plain.npz", frames=np.zeros((2, 8, 8, 3), np.uint8))
    with pytest.raises(InvalidInputError, match=r"not a labelled episode .*labels, objects, meta"):
        load_labelled(tmp_path / "plain.npz")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InvalidInputError, match="no labelled episodes"):
        find_labelled(tmp_path / "empty")


def test_fixture_manifest_counts_its_splits():
    manifest = json.loads((FIXTURE / "manifest.json").read_text())
    assert manifest["splits"]["held_out"]["scenarios"] == [
        "rocket_basic",
        "health_gathering_supreme",
    ]
    assert manifest["held_out_only_words"] == []
    assert manifest["splits"]["train"]["frames"] == 12
