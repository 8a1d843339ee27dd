"""The words and prompts shipped with the package (COPL's vocabulary, templates, negatives).

Kept as plain text files under ``reward_service/data`` (licences in ``data/LICENSES.md``) so they
can be read, diffed and replaced without touching code.
"""

from __future__ import annotations

import functools
import importlib.resources
from pathlib import Path

from ..errors import InvalidInputError
from ..options import MAX_VOCABULARY_WORDS, MAX_WORD_CHARS, normalize_word

__all__ = [
    "MAX_VOCABULARY_WORDS",
    "MAX_WORD_CHARS",
    "build_vocabulary",
    "default_vocabulary",
    "negative_prompts",
    "normalize_word",
    "prompt_templates",
    "read_vocabulary_file",
]


def _read_lines(name: str) -> tuple[str, ...]:
    text = importlib.resources.files("reward_service.data").joinpath(name).read_text("utf-8")
    return tuple(line.strip() for line in text.splitlines() if line.strip())


@functools.cache
def default_vocabulary() -> tuple[str, ...]:
    """COPL's 66 keywords (``keyword.txt``): the words a target competes against."""
    return _read_lines("vocabulary_keywords.txt")


def read_vocabulary_file(path: Path) -> tuple[str, ...]:
    """A user's default vocabulary (``--vocabulary-file``): one word per line, blank lines and
    ``#`` comments skipped, each word normalised as request words are, duplicates dropped.

    Raises:
        InvalidInputError: no words, a word too long, or more than the vocabulary allows.
    """
    lines = Path(path).expanduser().read_text("utf-8").splitlines()
    words = [line.strip() for line in lines if line.strip() and not line.lstrip().startswith("#")]
    if not words:
        raise InvalidInputError(f"vocabulary file {path} has no words")
    too_long = [w for w in words if len(w) > MAX_WORD_CHARS]
    if too_long:
        raise InvalidInputError(
            f"vocabulary file {path}: {too_long[0][:40]!r}... is longer than {MAX_WORD_CHARS}"
        )
    vocabulary = tuple(dict.fromkeys(normalize_word(w) for w in words))
    if len(vocabulary) >= MAX_VOCABULARY_WORDS:  # the target must still fit
        raise InvalidInputError(
            f"vocabulary file {path} has {len(vocabulary)} words; at most "
            f"{MAX_VOCABULARY_WORDS - 1} leave room for the target"
        )
    return vocabulary


@functools.cache
def prompt_templates() -> tuple[str, ...]:
    """The 85 prompt-ensemble templates, each with one ``{}`` for the word."""
    return _read_lines("prompt_templates.txt")


@functools.cache
def negative_prompts() -> tuple[str, ...]:
    """The 31 negative prompts of COPL's MineCLIP video reward."""
    return _read_lines("negative_prompts.txt")


def build_vocabulary(
    target: str, base: tuple[str, ...] | None = None, extra_words: tuple[str, ...] = ()
) -> tuple[str, ...]:
    """The words one frame's target competes against: base + extra words + target if absent.

    Order matters for nothing but reproducibility; duplicates are dropped keeping the first.

    Example:
        >>> build_vocabulary("mooshroom", base=("cow", "pig"), extra_words=("pig", "sky"))
        ('cow', 'pig', 'sky', 'mooshroom')
    """
    words = default_vocabulary() if base is None else base
    vocabulary = tuple(dict.fromkeys((*words, *extra_words, target)))
    if len(vocabulary) > MAX_VOCABULARY_WORDS:
        raise InvalidInputError(
            f"vocabulary has {len(vocabulary)} words; at most {MAX_VOCABULARY_WORDS} are allowed"
        )
    if len(vocabulary) < 2:
        raise InvalidInputError("the vocabulary needs at least one word besides the target")
    return vocabulary
