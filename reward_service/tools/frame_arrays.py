"""The frames array of a local ``.npy`` / ``.npz`` file, checked from its header before it is read.

``np.load`` inflates a whole ``.npz`` member before anything can look at it: a 2.4 MB zip bomb
whose ``frames.npy`` declares [20000, 160, 256, 3] costs 4.7 GB of memory and over a minute, and
an object array is a ``ValueError`` traceback. Here the member's ``.npy`` header (dtype, shape,
order) is read first, from the start of the (inflating) stream; the bytes it declares are
bounded (:data:`MAX_FRAMES_BYTES`), a large compressed member may not inflate more than
:data:`MAX_INFLATE_RATIO` times, and only the first ``max_frames`` frames are read, into one
preallocated array. Every refusal is one :class:`InvalidInputError` line naming the file.
"""

from __future__ import annotations

import math
import zipfile
import zlib
from pathlib import Path
from typing import IO

import numpy as np

from ..errors import InvalidInputError

MAX_FRAMES_BYTES = 4 * 1024**3
"""Most bytes of frames read from one array file (4 GiB: ~27,000 frames of 160×256)."""
MAX_INFLATE_RATIO = 200
"""Most a compressed member over :data:`RATIO_CHECKED_BYTES` may inflate. Recorded game frames
deflate a few times; a bomb inflates about a thousand times (deflate's ceiling)."""
RATIO_CHECKED_BYTES = 64 * 1024**2
"""Below this declared size the ratio is not checked: a small all-black episode (tests, a
dark cave) also inflates near deflate's ceiling, and costs little."""


def _refuse(path: Path, message: str) -> InvalidInputError:
    return InvalidInputError(f"{path}: {message}", details={"path": str(path)})


def _first_line(exc: BaseException) -> str:
    return (str(exc).splitlines() or [type(exc).__name__])[0]


def _header(stream: IO[bytes], path: Path) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran_order, dtype) of a ``.npy`` stream positioned at its start."""
    try:
        version = np.lib.format.read_magic(stream)
        if version == (1, 0):
            return np.lib.format.read_array_header_1_0(stream)
        return np.lib.format.read_array_header_2_0(stream)
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise _refuse(path, f"not a readable .npy array ({_first_line(exc)})") from None


def _read_frames(
    stream: IO[bytes], path: Path, max_frames: int, compressed_bytes: int | None
) -> np.ndarray:
    shape, fortran, dtype = _header(stream, path)
    if dtype.hasobject:
        raise _refuse(path, "holds Python objects, not frames: save a uint8 [T, H, W, 3] array")
    if dtype != np.uint8 or len(shape) != 4 or shape[-1] != 3:
        raise _refuse(path, f"frames must be uint8 [T, H, W, 3], got {dtype} {list(shape)}")
    if fortran:
        raise _refuse(path, "frames must be in C order (np.ascontiguousarray before saving)")
    declared = math.prod(shape)
    if compressed_bytes is not None and declared > RATIO_CHECKED_BYTES:
        ratio = declared / max(1, compressed_bytes)
        if ratio > MAX_INFLATE_RATIO:
            raise _refuse(
                path,
                f"its frames declare {list(shape)} ({declared} bytes) in {compressed_bytes} "
                f"compressed bytes: {ratio:.0f}× inflation, at most {MAX_INFLATE_RATIO}× is "
                "read (a zip bomb?)",
            )
    count = min(shape[0], max_frames)
    frame_bytes = math.prod(shape[1:])
    if count * frame_bytes > MAX_FRAMES_BYTES:
        raise _refuse(
            path,
            f"{count} frames of {list(shape[1:])} are {count * frame_bytes} bytes; at most "
            f"{MAX_FRAMES_BYTES} are read from one file (split the episode)",
        )
    frames = np.empty((count, *shape[1:]), dtype=np.uint8)
    buffer = memoryview(frames.reshape(-1))  # type: ignore[arg-type]  # ndarray is a buffer
    filled = 0
    while filled < len(buffer):
        got = stream.readinto(buffer[filled:])  # type: ignore[attr-defined]
        if not got:
            raise _refuse(path, f"ends after {filled} of its {len(buffer)} frame bytes")
        filled += got
    return frames


def read_frames_array(path: Path, max_frames: int) -> np.ndarray:
    """uint8 [min(T, max_frames), H, W, 3] from a ``.npy`` file or a ``.npz`` archive's
    ``frames`` array (or its only one).

    Raises:
        InvalidInputError: not an array file, not uint8 [T, H, W, 3] (object arrays
            included), a zip bomb, or more than :data:`MAX_FRAMES_BYTES` to read.
    """
    if path.suffix.lower() == ".npy":
        with path.open("rb") as stream:
            return _read_frames(stream, path, max_frames, None)
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise _refuse(path, f"not a .npz archive ({_first_line(exc)})") from None
    with archive:
        members = {info.filename.removesuffix(".npy"): info for info in archive.infolist()}
        names = list(members)
        name = "frames" if "frames" in members else names[0] if len(names) == 1 else None
        if name is None:
            raise _refuse(path, f"name the frames array 'frames' (has {names})")
        info = members[name]
        compressed = info.compress_size if info.compress_type != zipfile.ZIP_STORED else None
        try:
            with archive.open(info) as stream:
                return _read_frames(stream, path, max_frames, compressed)
        except (zipfile.BadZipFile, zlib.error, OSError, EOFError) as exc:
            raise _refuse(path, f"corrupt member {info.filename} ({_first_line(exc)})") from None
