"""``reward_service.tools.relabel`` in-process: episodes of every input kind, atomic outputs,
resuming.

(The Ray Data path is compared with this one in tests/ray/test_relabel_ray.py.)
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from reward_service.app import build_engine
from reward_service.config import Settings
from reward_service.engine import RewardEngine
from reward_service.tools.relabel import RelabelJob, find_episodes, read_episode, relabel


def tiny_settings(cache_dir: Path) -> Settings:
    return Settings(
        checkpoint="synthetic:0", model_preset="tiny", dtype="float32", cache_dir=cache_dir
    )


@pytest.fixture(scope="module")
def engine(tiny_engine: RewardEngine, tiny_cache_dir: Path) -> RewardEngine:
    """The command's engine, built as ``relabel`` builds it, on the session's warm text cache."""
    return build_engine(tiny_settings(tiny_cache_dir))


def write_episodes(root: Path) -> dict[str, np.ndarray]:
    """A frames folder, an .npz and an MJPG video; their frames as the reader must see them."""
    rng = np.random.default_rng(0)
    root.mkdir(parents=True, exist_ok=True)
    folder = rng.integers(0, 256, (5, 160, 256, 3), dtype=np.uint8)
    (root / "walk").mkdir()
    for index, frame in enumerate(folder):
        cv2.imwrite(str(root / "walk" / f"{index:04d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    packed = rng.integers(0, 256, (7, 120, 200, 3), dtype=np.uint8)  # resized like HTTP frames
    np.savez(root / "hunt.npz", frames=packed)
    video = cv2.VideoWriter(str(root / "dig.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 20, (256, 160))
    for frame in rng.integers(0, 256, (4, 160, 256, 3), dtype=np.uint8):
        video.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    video.release()
    return {"walk": folder, "hunt": packed}


def test_relabel_reads_each_kind_of_episode(tmp_path: Path):
    frames = write_episodes(tmp_path / "episodes")
    episodes = find_episodes([tmp_path / "episodes"])
    assert [e.name for e in episodes] == ["dig.avi", "hunt.npz", "walk"]
    np.testing.assert_array_equal(read_episode(episodes[2]), frames["walk"])  # PNG: lossless
    np.testing.assert_array_equal(read_episode(episodes[1]), frames["hunt"])
    assert read_episode(episodes[0]).shape == (4, 160, 256, 3)


def test_relabel_writes_the_engines_rewards_beside_the_inputs(tmp_path: Path, engine):
    frames = write_episodes(tmp_path)
    job = RelabelJob(target="cow", maps=True, batch_frames=3)  # batches split the episode
    summary = relabel(find_episodes([tmp_path]), job, engine=engine)
    assert [p.name for p in summary.scored] == ["dig.avi", "hunt.npz", "walk"]
    assert summary.frames == 16 and not summary.skipped
    for name in ("walk", "hunt"):
        with np.load(tmp_path / f"{name}.rewards.npz") as written:
            expected = engine.rewards(frames[name], targets="cow")
            np.testing.assert_allclose(written["rewards"], expected.rewards, atol=1e-6, rtol=0)
            np.testing.assert_allclose(written["maps"], expected.maps, atol=1e-6, rtol=0)
            assert np.all(written["rewards"] > 0)
            assert bool(written["synthetic"]) and list(written["targets"]) == ["cow"] * len(
                frames[name]
            )


def test_relabel_resumes_without_recomputing_finished_episodes(tmp_path: Path, engine):
    write_episodes(tmp_path / "in")
    episodes = find_episodes([tmp_path / "in"])
    job = RelabelJob(instruction="hunt a cow", output=tmp_path / "out")
    # a crash mid-write leaves only a temporary file: it does not count as finished
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / ".walk.rewards.npz.123.tmp").write_bytes(b"partial")

    def interrupt(episode: Path) -> None:
        raise KeyboardInterrupt  # Ctrl-C right after the first episode was written

    with pytest.raises(KeyboardInterrupt):
        relabel(episodes, job, engine=engine, on_scored=interrupt)
    assert sorted(p.name for p in (tmp_path / "out").glob("*.rewards.npz")) == ["dig.rewards.npz"]
    first = (tmp_path / "out" / "dig.rewards.npz").read_bytes()

    resumed = relabel(episodes, job, engine=engine)
    assert [p.name for p in resumed.skipped] == ["dig.avi"]
    assert [p.name for p in resumed.scored] == ["hunt.npz", "walk"]
    assert (tmp_path / "out" / "dig.rewards.npz").read_bytes() == first  # not rewritten
    again = relabel(episodes, job, engine=engine)
    assert not again.scored and len(again.skipped) == 3


def test_relabel_refuses_two_episodes_writing_one_output(tmp_path: Path, engine):
    write_episodes(tmp_path / "a")
    write_episodes(tmp_path / "b")
    episodes = find_episodes([tmp_path / "a", tmp_path / "b"])
    with pytest.raises(Exception, match="would both write"):
        relabel(episodes, RelabelJob(target="cow", output=tmp_path / "out"), engine=engine)


def test_relabel_command_scores_then_skips(
    tmp_path: Path,
    tiny_engine: RewardEngine,
    tiny_cache_dir: Path,
    capsys: pytest.CaptureFixture[str],
):
    from reward_service.cli import main

    write_episodes(tmp_path / "episodes")
    argv = [
        "relabel", str(tmp_path / "episodes"), "--target", "cow", "--kernel", "linear",
        "--maps", "--no-progress", "--checkpoint", "synthetic:0", "--model-preset", "tiny",
        "--dtype", "float32", "--cache-dir", str(tiny_cache_dir),
    ]  # fmt: skip
    assert main(argv) == 0
    first = capsys.readouterr()
    assert "scored 3 episodes (16 frames), skipped 0" in first.out
    assert "synthetic" in first.err
    with np.load(tmp_path / "episodes" / "walk.rewards.npz") as written:
        assert written["maps"].shape == (5, 10, 16)
    assert main(argv) == 0
    assert "scored 0 episodes (0 frames), skipped 3 already done" in capsys.readouterr().out
