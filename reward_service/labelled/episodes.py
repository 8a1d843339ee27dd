"""Reading labelled episodes, and laying an object's mask over the service's patch grid.

An episode is one ``.npz`` (written by :mod:`.record`), which ``inspect`` and ``relabel`` read as
they read any ``.npz`` (its ``frames`` member):

* ``frames`` uint8 [T, 240, 320, 3] RGB;
* ``labels`` uint8 [T, 240, 320]: ViZDoom's labels buffer (the label value drawn at each pixel,
  0 none);
* ``objects``: a JSON string (numpy 0-d unicode), per frame a list of
  ``{"value", "name", "x", "y", "width", "height"}`` (ViZDoom's ``state.labels``, the bounding
  box in screen pixels; the player excluded);
* ``meta``: a JSON string ``{"scenario", "map", "seed", "split", "policy", ...}``.

Everything loads with ``allow_pickle=False``.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInputError

__all__ = [
    "PATCH_PIXELS",
    "LabelledEpisode",
    "find_labelled",
    "load_labelled",
    "object_mask",
    "patch_fractions",
    "read_objects",
]

PATCH_PIXELS = 16
"""A backend's patch side in input pixels: its grid is input_size / 16 (10×16 at 160×256)."""

MEMBERS = ("frames", "labels", "objects", "meta")


@dataclass(frozen=True)
class LabelledEpisode:
    """One recorded episode. ``objects[t]`` lists frame t's labelled objects."""

    path: Path
    frames: np.ndarray  # uint8 [T, H, W, 3]
    labels: np.ndarray  # uint8 [T, H, W]
    objects: list[list[dict[str, Any]]]
    meta: dict[str, Any]

    def mask(self, t: int, class_names: Iterable[str]) -> np.ndarray:
        """bool [H, W]: the pixels of frame ``t`` showing any object of these classes."""
        return object_mask(self.labels[t], self.objects[t], class_names)


def object_mask(
    labels: np.ndarray, objects: Sequence[dict[str, Any]], class_names: Iterable[str]
) -> np.ndarray:
    """bool [H, W]: pixels whose label value belongs to an object of one of ``class_names``.

    Example:
        >>> labels = np.zeros((2, 3), np.uint8); labels[1, 2] = 7
        >>> object_mask(labels, [{"value": 7, "name": "Medikit"}], {"Medikit"}).sum()
        np.int64(1)
    """
    names = set(class_names)
    values = [int(o["value"]) for o in objects if o["name"] in names]
    return np.isin(labels, values) if values else np.zeros(labels.shape, dtype=bool)


def _overlaps(pixels: int, patches: int) -> np.ndarray:
    """float64 [patches, pixels]: the share of patch i's extent that pixel j covers.

    Patch i spans pixels [i·n/p, (i+1)·n/p) of the frame: the frame is resized to p·16 pixels and
    cut into 16-pixel patches, so the patches are laid proportionally over the original pixels
    (a pixel on a boundary is split between two patches by length)."""
    edges = np.arange(patches + 1, dtype=np.float64) * pixels / patches  # [p + 1]
    left = np.arange(pixels, dtype=np.float64)  # [n]
    start = np.maximum(edges[:-1, None], left[None, :])
    stop = np.minimum(edges[1:, None], left[None, :] + 1.0)
    return np.clip(stop - start, 0.0, None) / (pixels / patches)


def patch_fractions(mask: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """The fraction of each patch's area on the object: float32 [rows, cols] in [0, 1].

    Args:
        mask: bool [H, W] object pixels of a frame.
        grid: the served map's (rows, cols), e.g. (15, 20) for an OpenCLIP ViT at 240×320.

    The patches are laid over the frame exactly as the service lays them: it resizes the frame
    to ``(rows·16, cols·16)`` (:func:`reward_service.frames.resize_uint8`) and cuts 16-pixel
    patches, so patch (r, c) covers rows [r·H/rows, (r+1)·H/rows) and columns
    [c·W/cols, (c+1)·W/cols) of the original frame. Exact area weights, no resampling.

    Example:
        >>> mask = np.zeros((240, 320), bool); mask[:16, :16] = True
        >>> patch_fractions(mask, (15, 20))[0, :2].tolist()
        [1.0, 0.0]
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be [H, W], got shape {list(mask.shape)}")
    rows, cols = grid
    height, width = mask.shape
    if height % rows == 0 and width % cols == 0:  # whole pixels per patch: the same, faster
        blocks = mask.reshape(rows, height // rows, cols, width // cols)
        return blocks.mean(axis=(1, 3), dtype=np.float64).astype(np.float32)
    by_row = _overlaps(mask.shape[0], rows)  # [rows, H]
    by_col = _overlaps(mask.shape[1], cols)  # [cols, W]
    fractions = by_row @ mask.astype(np.float64) @ by_col.T  # [rows, cols]
    return np.clip(fractions, 0.0, 1.0).astype(np.float32)


def check_members(path: Path, members: list[str]) -> None:
    """:class:`InvalidInputError` naming what an ``.npz`` lacks to be a labelled episode."""
    missing = [name for name in MEMBERS if name not in members]
    if missing:
        raise InvalidInputError(
            f"{path}: not a labelled episode (no {', '.join(missing)}; "
            "record one with `reward-service record-vizdoom`)"
        )


def load_labelled(path: Path) -> LabelledEpisode:
    """Read one episode; :class:`InvalidInputError` naming what is missing if it is not one."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            check_members(path, archive.files)
            frames, labels = archive["frames"], archive["labels"]
            objects, meta = json.loads(str(archive["objects"])), json.loads(str(archive["meta"]))
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise InvalidInputError(f"{path}: cannot read a labelled episode ({exc})") from exc
    if frames.dtype != np.uint8 or frames.ndim != 4 or labels.shape != frames.shape[:3]:
        raise InvalidInputError(
            f"{path}: frames {frames.dtype} {list(frames.shape)} and labels "
            f"{list(labels.shape)} are not uint8 [T, H, W, 3] and [T, H, W]"
        )
    if len(objects) != len(frames):
        raise InvalidInputError(f"{path}: {len(objects)} object lists for {len(frames)} frames")
    return LabelledEpisode(Path(path), frames, labels, objects, meta)


def read_objects(path: Path) -> tuple[list[list[dict[str, Any]]], dict[str, Any]]:
    """An episode's ``objects`` and ``meta`` without decompressing its frames (a cheap check
    of a whole folder before the work); :class:`InvalidInputError` if it is not an episode."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            check_members(path, archive.files)
            return json.loads(str(archive["objects"])), json.loads(str(archive["meta"]))
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise InvalidInputError(f"{path}: cannot read a labelled episode ({exc})") from exc


def find_labelled(root: Path) -> list[Path]:
    """The episodes under ``root`` (a recording, a split folder, or one ``.npz``), sorted.

    Raises :class:`InvalidInputError` if there are none."""
    root = Path(root)
    if root.is_file():
        paths = [root]
    elif root.is_dir():
        paths = sorted(p for p in root.rglob("*.npz") if not p.name.endswith(".rewards.npz"))
    else:
        raise InvalidInputError(f"{root}: no such file or folder")
    if not paths:
        raise InvalidInputError(
            f"{root}: no labelled episodes (.npz) in it; record some with "
            "`reward-service record-vizdoom OUT`"
        )
    return paths
