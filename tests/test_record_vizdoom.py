"""``reward-service record-vizdoom`` on real ViZDoom (headless): masks agree with ViZDoom's own
boxes, the same seed records the same files, and the command writes the documented layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from reward_service.cli import main
from reward_service.labelled.episodes import find_labelled, load_labelled
from reward_service.labelled.record import RecordJob, record

from .labelled_checks import checked_objects, episode_disagreements, mutations

pytestmark = pytest.mark.slow  # ViZDoom starts its game per episode: seconds each

SCENARIOS = ("basic", "deadly_corridor")  # one monster; several monsters, armour, dead bodies


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("recording")
    record(RecordJob(out, scenarios=SCENARIOS, episodes=1, frames_per_episode=16), progress=False)
    return out


def test_record_masks_agree_with_vizdooms_boxes_and_mistakes_do_not(recording: Path):
    for path in find_labelled(recording):
        episode = load_labelled(path)
        assert checked_objects(episode.objects) >= 10
        assert episode_disagreements(episode.labels, episode.objects) == [], path
        for name, labels in mutations(episode.labels).items():
            assert episode_disagreements(labels, episode.objects), f"{path.name}: {name}"


def test_record_keeps_frames_with_objects_and_a_few_without(recording: Path):
    manifest = json.loads((recording / "manifest.json").read_text())
    train = manifest["splits"]["train"]
    assert train["scenarios"] == list(SCENARIOS) and train["frames"] == 32
    assert 0 < train["frames_without_objects"] <= 0.2 * 32 + 2
    classes = manifest["scenarios"]["deadly_corridor"]["classes"]
    assert {"Zombieman", "ShotgunGuy"} <= set(classes) and "DoomPlayer" not in classes


def test_record_is_deterministic_by_seed(recording: Path, tmp_path: Path):
    again, other = tmp_path / "again", tmp_path / "other"
    record(RecordJob(again, scenarios=SCENARIOS[:1], episodes=1, frames_per_episode=16), False)
    record(
        RecordJob(other, scenarios=SCENARIOS[:1], episodes=1, frames_per_episode=16, seed=1), False
    )
    name = "train/basic-0-0.npz"
    first, second = np.load(recording / name), np.load(again / name)
    for member in ("frames", "labels", "objects", "meta"):
        np.testing.assert_array_equal(first[member], second[member], err_msg=member)
    different = np.load(other / "train/basic-1-0.npz")["frames"]
    assert not np.array_equal(first["frames"], different)


def test_record_vizdoom_command_writes_the_documented_layout(tmp_path: Path, capsys):
    out = tmp_path / "vizdoom"
    argv = ["record-vizdoom", str(out), "--scenarios", "basic", "rocket_basic"]
    assert main([*argv, "--episodes", "1", "--frames-per-episode", "3", "--every", "8"]) == 0
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
        "held_out/rocket_basic-0-0.npz",
        "manifest.json",
        "train/basic-0-0.npz",
        "words.json",
    ]
    meta = load_labelled(out / "held_out/rocket_basic-0-0.npz").meta
    assert (meta["scenario"], meta["split"], meta["seed"], meta["every_tics"]) == (
        "rocket_basic", "held_out", 0, 8,
    )  # fmt: skip
    assert "held_out: 1 episodes, 3 frames" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        main(["record-vizdoom", str(out), "--scenarios", "nowhere"])
    assert exit_info.value.code == 2


def test_record_reproduces_the_committed_fixture(tmp_path: Path):
    """tests/data/vizdoom was recorded by this recorder (its README gives the command): the same
    command records the same arrays here, so the fixture is what the recorder makes (a change to
    the policy's draws must rename POLICY and re-record it)."""
    fixture = Path(__file__).parent / "data" / "vizdoom" / "train" / "basic-0-0.npz"
    record(
        RecordJob(tmp_path, scenarios=("basic",), episodes=1, frames_per_episode=6, every=8), False
    )
    again, committed = np.load(tmp_path / "train/basic-0-0.npz"), np.load(fixture)
    for member in ("frames", "labels", "objects", "meta"):
        np.testing.assert_array_equal(again[member], committed[member], err_msg=member)
