"""Hostile local array files (issue 26 item 6): ``inspect`` and ``relabel`` read a ``.npz`` /
``.npy`` episode's header before its frames, so a zip bomb, an object array or a header that
declares more than can be read is one line on stderr, not gigabytes of memory or a traceback."""

from __future__ import annotations

import io
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from reward_service.cli import main
from reward_service.errors import InvalidInputError
from reward_service.tools.frame_arrays import MAX_FRAMES_BYTES, read_frames_array
from reward_service.tools.inspect_episodes import load_episode
from reward_service.tools.relabel import read_episode

TINY_FLAGS = ["--checkpoint", "synthetic:0", "--model-preset", "tiny", "--dtype", "float32"]
BOMB_SHAPE = (700, 160, 256, 3)  # 86 MB of zeros (over RATIO_CHECKED_BYTES): an 84 kB member


def npy_header(shape: tuple[int, ...], descr: str = "|u1") -> bytes:
    header = {"descr": descr, "fortran_order": False, "shape": shape}
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, header)
    return out.getvalue()  # magic, length and header


def zip_bomb(path: Path, shape: tuple[int, ...] = BOMB_SHAPE) -> Path:
    """A ``.npz`` whose deflated ``frames.npy`` declares ``shape`` of zeros, written in chunks
    (the array never exists in this process either)."""
    chunk = bytes(16 * 1024 * 1024)
    left = int(np.prod(shape))
    with (
        zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive,
        archive.open("frames.npy", "w", force_zip64=True) as member,
    ):
        member.write(npy_header(shape))
        while left:
            member.write(chunk[: min(left, len(chunk))])
            left -= min(left, len(chunk))
    return path


@pytest.fixture(scope="module")
def bomb(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return zip_bomb(tmp_path_factory.mktemp("bomb") / "bomb.npz")


def test_frame_arrays_zip_bomb_refused_from_the_header(bomb: Path, tmp_path: Path, capsys):
    assert bomb.stat().st_size < 1_000_000  # 86 MB declared
    tracemalloc.start()
    try:
        for read in (load_episode, read_episode):
            with pytest.raises(InvalidInputError, match="zip bomb") as refused:
                read(bomb)
            assert "inflation" in str(refused.value)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 * 1024 * 1024, peak  # no frame was allocated
    argv = ["inspect", str(bomb), "--target", "cow", "--out", str(tmp_path / "out")]
    assert main([*argv, *TINY_FLAGS]) == 2
    err = capsys.readouterr().err
    assert "zip bomb" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_frame_arrays_object_arrays_are_one_line(tmp_path: Path, capsys):
    objects = tmp_path / "objects.npz"
    np.savez(objects, frames=np.array([{"a": 1}, None], dtype=object))
    with pytest.raises(InvalidInputError, match="Python objects"):
        load_episode(objects)
    argv = ["inspect", str(objects), "--target", "cow", "--out", str(tmp_path / "out")]
    assert main([*argv, *TINY_FLAGS]) == 2
    err = capsys.readouterr().err
    assert "Python objects" in err and "Traceback" not in err and "allow_pickle" not in err


def test_frame_arrays_read_at_most_max_frames_and_what_the_header_declares(tmp_path: Path):
    frames = np.random.default_rng(0).integers(0, 256, (5, 8, 8, 3), dtype=np.uint8)
    for name, save in (("stored.npz", np.savez), ("deflated.npz", np.savez_compressed)):
        save(tmp_path / name, frames=frames)
        np.testing.assert_array_equal(read_frames_array(tmp_path / name, 2), frames[:2])
        np.testing.assert_array_equal(read_frames_array(tmp_path / name, 99), frames)
    np.save(tmp_path / "plain.npy", frames)
    np.testing.assert_array_equal(read_frames_array(tmp_path / "plain.npy", 3), frames[:3])
    # A header may declare anything: more frames than the file holds, or more than is read.
    huge = tmp_path / "huge.npy"
    huge.write_bytes(npy_header((100_000, 160, 256, 3)) + bytes(1000))
    with pytest.raises(InvalidInputError, match=f"at most {MAX_FRAMES_BYTES}"):
        read_episode(huge)
    with pytest.raises(InvalidInputError, match="ends after 1000"):
        load_episode(huge, max_frames=2)
    fortran = tmp_path / "fortran.npy"
    np.save(fortran, np.asfortranarray(frames))
    with pytest.raises(InvalidInputError, match="C order"):
        load_episode(fortran)
