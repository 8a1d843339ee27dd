"""Recorded ViZDoom episodes → frames and per-patch object fractions, the trainer's targets.

Episodes are ``reward-service record-vizdoom``'s (:mod:`reward_service.labelled.episodes`: one
``<split>/<scenario>-<seed>-<n>.npz`` each). A ViZDoom class name becomes the word a user types
through the recording's word table; classes without a word (bullet puffs, blood, ammo) are
scenery. The fractions lay each word's mask over the service's patch grid
(:func:`~reward_service.labelled.episodes.patch_fractions`, as the service resizes frames).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..labelled.episodes import find_labelled, load_labelled, patch_fractions
from ..labelled.words import WordTable

__all__ = ["PatchTargets", "episode_files", "load_patch_targets"]


@dataclass(frozen=True)
class PatchTargets:
    """Frames of one split and how much of each patch each object word covers.

    Attributes:
        frames: uint8 [N, H, W, 3], as recorded.
        fractions: float16 [N, rows, cols, K], share of each patch's pixels on word k's objects.
        words: the K object words, in column order.
        scenarios: N scenario names (``meta``), one per frame.
        episodes: int [N], which of the files each frame comes from.
    """

    frames: np.ndarray
    fractions: np.ndarray
    words: tuple[str, ...]
    scenarios: tuple[str, ...]
    episodes: np.ndarray


def episode_files(root: Path, split: str) -> list[Path]:
    """The episodes of ``split`` under a recording ``root``, in a fixed (sorted) order."""
    return find_labelled(Path(root) / split)


def load_patch_targets(
    files: Sequence[Path],
    words_table: WordTable,
    grid: tuple[int, int],
    *,
    words: Sequence[str] | None = None,
    max_frames_per_episode: int | None = None,
) -> PatchTargets:
    """Frames and per-word patch fractions of ``files``.

    Args:
        files: episode ``.npz`` files.
        words_table: ViZDoom class name → object word (classes outside it are scenery).
        grid: (rows, cols) of the model's patch grid at its input size.
        words: the object words to keep, in order; ``None`` = every word seen, sorted.
        max_frames_per_episode: keep this many frames of each episode, evenly spaced.
    """
    frames, masks, scenarios, episodes = [], [], [], []
    for number, path in enumerate(files):
        episode = load_labelled(path)
        picks = _evenly(len(episode.frames), max_frames_per_episode)
        frames.append(episode.frames[picks])
        scenario = str(episode.meta.get("scenario", path.stem.rsplit("-", 2)[0]))
        for t in picks:
            by_word: dict[str, list[str]] = {}
            for obj in episode.objects[t]:
                if (word := words_table.word(obj["name"])) is not None:
                    by_word.setdefault(word, []).append(obj["name"])
            masks.append((episode, int(t), by_word))
            scenarios.append(scenario)
            episodes.append(number)
    kept = tuple(words) if words is not None else tuple(sorted({w for *_, b in masks for w in b}))
    fractions = np.zeros((len(masks), *grid, len(kept)), dtype=np.float16)  # [N, rows, cols, K]
    for index, (episode, t, by_word) in enumerate(masks):
        for column, word in enumerate(kept):
            if word in by_word:
                fractions[index, ..., column] = patch_fractions(
                    episode.mask(t, by_word[word]), grid
                )
    return PatchTargets(
        np.concatenate(frames), fractions, kept, tuple(scenarios), np.array(episodes, dtype=int)
    )


def _evenly(count: int, keep: int | None) -> np.ndarray:
    """Indices of ``keep`` frames of ``count``, evenly spaced (all of them for ``None``)."""
    if keep is None or keep >= count:
        return np.arange(count)
    return np.linspace(0, count - 1, keep).round().astype(int)
