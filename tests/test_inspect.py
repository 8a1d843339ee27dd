"""``reward-service inspect``: real episodes in, one GIF + HTML + CSV per episode out.

The files are read back as a user would: the CSV's numbers against the engine's own, the GIF's
frames against the overlay of each frame, the HTML for anything it would fetch.
"""

from __future__ import annotations

import base64
import csv
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from reward_service.cli import main
from reward_service.overlay import render_overlay
from reward_service.tools.inspect_episodes import (
    CURVE_ROWS,
    VIDEO_WINDOW,
    load_episode,
    report_name,
)
from tests.conftest import FRAMES_DIR, read_frame

TINY_FLAGS = ["--checkpoint", "synthetic:0", "--model-preset", "tiny", "--dtype", "float32"]
COW = [f"cow_hunt/{n}.png" for n in (100, 101, 102, 103, 104)]
PIG = ["pig_hunt/000.png", "pig_hunt/001.png", "pig_hunt/002.png"]


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    for name in list(os.environ):
        if name.startswith("REWARD_SERVICE_"):
            monkeypatch.delenv(name)


def episode_dir(root: Path, names: list[str]) -> Path:
    root.mkdir(parents=True)
    for index, name in enumerate(names):
        shutil.copy(FRAMES_DIR / name, root / f"{index:03d}.png")
    return root


def blocks(image: np.ndarray) -> np.ndarray:
    height, width = image.shape[:2]
    small = (width // 8, height // 8)
    return cv2.resize(image.astype(np.float32), small, interpolation=cv2.INTER_AREA)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


def test_inspect_writes_one_report_per_episode(tiny_engine, tiny_cache_dir, tmp_path, capsys):
    """The session's tiny engine (float32, warm text cache in ``tiny_cache_dir``) is what the
    CLI loads from the same flags and cache."""
    engine, cache = tiny_engine, tiny_cache_dir
    first = episode_dir(tmp_path / "run_a" / "episode", COW)
    second = episode_dir(tmp_path / "run_b" / "episode", PIG)  # the same name, another run
    npz = tmp_path / "arrays" / "episode.npz"
    npz.parent.mkdir()
    np.savez(npz, frames=np.stack([read_frame(name) for name in PIG]))
    out = tmp_path / "reports"
    argv = ["inspect", str(first), str(second), str(npz), "--target", "cow", "--out", str(out)]
    assert main([*argv, *TINY_FLAGS, "--cache-dir", str(cache)]) == 0
    captured = capsys.readouterr()
    assert "synthetic" in captured.err.lower()
    assert re.search(r"scoring episode: 100%.*5/5", captured.err)  # the progress bar
    written = sorted(p.name for p in out.iterdir())
    assert len(written) == 9 and len({Path(n).stem for n in written}) == 3
    assert sorted(captured.out.split()) == sorted(str(out / name) for name in written)

    for source, names in ((first, COW), (second, PIG), (npz, PIG)):
        stem = out / report_name(source)
        frames = [read_frame(name) for name in names]
        expected = engine.rewards(frames, targets="cow", return_embeddings=True)
        rows = read_csv(stem.with_suffix(".csv"))
        assert [int(row["frame"]) for row in rows] == list(range(len(names)))
        focal = [float(row["focal_reward"]) for row in rows]
        assert focal == pytest.approx(expected.rewards, abs=1e-6)
        assert len(set(np.round(expected.rewards, 6))) == len(names)  # a swapped row would show
        # the video reward of the last frame: its window, padded in front with the black frame
        window = np.concatenate(
            [np.repeat(engine.pad_embedding()[None], VIDEO_WINDOW, 0), expected.embeddings]
        )[-VIDEO_WINDOW:]
        last = engine.mineclip_rewards(window[None], "cow")[0]
        assert float(rows[-1]["mineclip_reward"]) == pytest.approx(last, abs=1e-6)

        ok, animation = cv2.imreadanimation(str(stem.with_suffix(".gif")))
        assert ok and len(animation.frames) == len(names)
        for index, bgr in enumerate(animation.frames):
            assert bgr.shape[:2] == (320 + CURVE_ROWS, 512)
            drawn = render_overlay(
                frames[index], expected.maps[index], target="cow",
                reward=float(expected.rewards[index]), synthetic=True,
            )  # fmt: skip
            shown = cv2.cvtColor(bgr[:320, :, :3], cv2.COLOR_BGR2RGB)
            # a GIF has a 256-colour dithered palette: compare 8x8-pixel block means
            assert np.abs(blocks(shown) - blocks(drawn)).mean() < 2, (source, index)
        curves = [frame[320:] for frame in animation.frames]
        assert not np.array_equal(curves[0], curves[-1])  # the marker moves along the curve

        page = stem.with_suffix(".html").read_text()
        assert "SYNTHETIC" in page
        assert re.findall(r'(?:src|href)="(?!data:)', page) == []  # nothing to fetch
        inline = re.search(r'src="data:image/gif;base64,([^"]+)"', page)
        assert inline and base64.b64decode(inline.group(1)) == stem.with_suffix(".gif").read_bytes()
        assert page.count("<tr><td>") == len(names)


def test_inspect_report_names_never_collide() -> None:
    names = {
        report_name(Path("/data/run_a/episode.mp4")),
        report_name(Path("/data/run_b/episode.mp4")),
        report_name(Path("/other/run_a/episode.mp4")),  # same parent name, another path
        report_name(Path("/data/run_a/episode.npz")),
    }
    assert len(names) == 4
    assert report_name(Path("/data/run_a/episode.mp4")).startswith("run_a_episode-")


def test_inspect_reads_videos_and_gifs(tmp_path) -> None:
    frames = [read_frame(name) for name in COW]
    animation = cv2.Animation()
    animation.frames = [cv2.cvtColor(f, cv2.COLOR_RGB2BGR) for f in frames]
    animation.durations = [100] * len(frames)
    gif = tmp_path / "clip.gif"
    assert cv2.imwriteanimation(str(gif), animation)
    episode = load_episode(gif)
    assert len(episode.frames) == len(COW) and episode.frames[0].shape == (160, 256, 3)
    assert np.abs(blocks(episode.frames[2]) - blocks(frames[2])).mean() < 2
    assert len(load_episode(gif, max_frames=2).frames) == 2


def test_inspect_refuses_what_it_cannot_read(tmp_path, capsys) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    bad = tmp_path / "floats.npy"
    np.save(bad, np.zeros((2, 8, 8, 3), np.float32))
    for path, message in ((empty, "no PNG or JPEG"), (bad, "uint8 [T, H, W, 3]")):
        argv = ["inspect", str(path), "--target", "cow", "--out", str(tmp_path / "out")]
        assert main([*argv, *TINY_FLAGS]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # refused before any model was loaded


def test_inspect_csv_cells_never_start_a_formula() -> None:
    """A frame or target name starting with =, +, -, @ (a file named ``=HYPERLINK(...).png``)
    is written as text (a leading '), so a spreadsheet never runs it; numbers stay numbers."""
    from reward_service.tools.inspect_episodes import Episode, EpisodeReport, rewards_csv

    names = ['=HYPERLINK("http://x").png', "+1.png", "@sum.png", "plain.png"]
    frames = [np.zeros((4, 4, 3), np.uint8)] * len(names)
    report = EpisodeReport(
        Episode(Path("ep"), frames, names),
        ["-cow", "cow", "cow", "=pig"],
        np.array([-0.5, 0.1, 0.2, 0.3], np.float32),
        np.zeros(4, np.float32),
        np.zeros((4, 2, 2), np.float32),
        synthetic=True,
    )
    rows = list(csv.DictReader(rewards_csv(report).splitlines()))
    assert [row["name"] for row in rows] == ["'" + names[0], "'+1.png", "'@sum.png", "plain.png"]
    assert [row["target"] for row in rows] == ["'-cow", "cow", "cow", "'=pig"]
    assert rows[0]["focal_reward"] == "-0.500000"  # a negative number is not text
