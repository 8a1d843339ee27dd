"""The word table: ViZDoom class names → the word a user would type as the target.

ViZDoom names object classes as the engine does (``Cacodemon``, ``CustomMedikit``,
``MarineChainsawVzd``); a user asks the service for "cacodemon" or "medkit". The table ships as
``reward_service/data/vizdoom_words.json`` and the recorder copies it beside its episodes, so an
evaluation reads the words its data was recorded with. Classes outside the table (the player,
blood, bullet puffs) are recorded in the episodes but never evaluated.

Example:
    >>> table = load_words()
    >>> table.word("Cacodemon"), table.classes_for("monster")
    ('cacodemon', ('Cacodemon',))
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from ..errors import InvalidInputError

__all__ = ["WordTable", "load_words", "words_json"]

PLAYER_CLASS = "DoomPlayer"
"""The player's own label: ViZDoom lists it in every frame; never an object on screen."""


@dataclass(frozen=True)
class WordTable:
    """Class name → (word, aliases). ``words`` are the targets sent to the service."""

    entries: dict[str, tuple[str, tuple[str, ...]]]

    def word(self, class_name: str) -> str | None:
        """The target word for a ViZDoom class, or None if the table does not evaluate it."""
        entry = self.entries.get(class_name)
        return entry[0] if entry else None

    def classes_for(self, word: str) -> tuple[str, ...]:
        """The classes a word (or an alias) names, in table order; empty if none."""
        key = word.strip().lower()
        return tuple(
            name for name, (main, aliases) in self.entries.items() if key == main or key in aliases
        )

    def check_word(self, word: str) -> tuple[str, ...]:
        """:meth:`classes_for`, raising :class:`InvalidInputError` naming the known words."""
        classes = self.classes_for(word)
        if not classes:
            known = ", ".join(sorted({w for w, _ in self.entries.values()}))
            raise InvalidInputError(f"the word table has no object {word!r} (it has: {known})")
        return classes

    @property
    def words(self) -> list[str]:
        """Every distinct target word, in table order."""
        return list(dict.fromkeys(w for w, _ in self.entries.values()))


def words_json() -> str:
    """The shipped table's JSON text (the recorder writes it beside the episodes)."""
    return resources.files("reward_service").joinpath("data/vizdoom_words.json").read_text()


def load_words(path: Path | None = None) -> WordTable:
    """The table at ``path`` (a recording's ``words.json``), else the shipped one."""
    text = path.read_text() if path is not None else words_json()
    try:
        classes = json.loads(text)["classes"]
        entries = {
            str(name): (str(e["word"]).lower(), tuple(str(a).lower() for a in e["aliases"]))
            for name, e in classes.items()
        }
    except (ValueError, KeyError, TypeError) as exc:
        name = path or "vizdoom_words.json"
        raise InvalidInputError(f"{name}: not a word table ({exc})") from exc
    return WordTable(entries)
