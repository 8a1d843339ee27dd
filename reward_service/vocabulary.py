"""The words and prompts shipped with the package (COPL's vocabulary, templates, negatives).

Kept as plain text files under ``reward_service/data`` (licences in ``data/LICENSES.md``) so they
can be read, diffed and replaced without touching code.
"""

from __future__ import annotations

import functools
import importlib.resources

from .errors import InvalidInputError
from .options import MAX_VOCABULARY_WORDS, MAX_WORD_CHARS, normalize_word

__all__ = [
    "MAX_VOCABULARY_WORDS",
    "MAX_WORD_CHARS",
    "build_vocabulary",
    "default_vocabulary",
    "negative_prompts",
    "normalize_word",
    "prompt_templates",
]


def _read_lines(name: str) -> tuple[str, ...]:
    text = importlib.resources.files("reward_service.data").joinpath(name).read_text("utf-8")
    return tuple(line.strip() for line in text.splitlines() if line.strip())


@functools.cache
def default_vocabulary() -> tuple[str, ...]:
    """COPL's 66 keywords (``keyword.txt``): the words a target competes against."""
    return _read_lines("vocabulary_keywords.txt")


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
