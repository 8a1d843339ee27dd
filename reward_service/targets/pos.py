"""Parts of speech of English words, from LemmInflect's lexicon (shipped inside its wheel).

The general rules (:mod:`.general`) must never return a non-noun as a target ("fast as
possible", "close", "should walk up"). Which words can be nouns is a fact of English, not of a
game, so it comes from a maintained lexicon (LemmInflect's tables, built from the NIH SPECIALIST
lexicon, about 1 MB and read from the installed package: nothing is downloaded) rather than
from ever longer hand lists. Closed classes (determiners, pronouns, prepositions) stay in
:mod:`.general`: they are short and the lexicon files them under ``NOUN`` ("it", "what").

Loaded on the first general-domain resolution, not at import: ``import reward_service`` and
``reward-service --help`` stay light, and the MineCLIP (Minecraft) rules never load it.
"""

from __future__ import annotations

from functools import lru_cache

NOUN, VERB, ADJ, ADV, AUX = "NOUN", "VERB", "ADJ", "ADV", "AUX"
_CACHE_WORDS = 65536
"""Bounded: instructions are free text, so the set of words seen has no natural limit."""


@lru_cache(maxsize=_CACHE_WORDS)
def parts_of_speech(word: str) -> frozenset[str]:
    """The universal POS tags ``word`` (lowercase, any inflection) can have; empty if unknown.

    >>> sorted(parts_of_speech("close"))
    ['ADJ', 'ADV', 'NOUN', 'VERB']
    >>> sorted(parts_of_speech("zombies")), sorted(parts_of_speech("cacodemon"))
    (['NOUN'], [])
    """
    from lemminflect import getAllLemmas  # ~1 s to load its tables: only when first needed

    return frozenset(tag if tag != "PROPN" else NOUN for tag in getAllLemmas(word))


@lru_cache(maxsize=_CACHE_WORDS)
def noun_lemma(word: str) -> str | None:
    """The lexicon's singular of a noun ("knives" → "knife"), ``None`` if it knows no noun."""
    from lemminflect import getAllLemmas

    lemmas = getAllLemmas(word).get(NOUN)
    return lemmas[0] if lemmas else None


def can_be_noun(word: str) -> bool:
    """A noun in the lexicon, or a word it does not know: game objects ("medkit", "imp")."""
    tags = parts_of_speech(word)
    return not tags or NOUN in tags


def can_be_verb(word: str) -> bool:
    return VERB in parts_of_speech(word)


def is_adverb_only(word: str) -> bool:
    """ "maybe", "quickly", "here": skipped before a verb, never part of a noun phrase."""
    tags = parts_of_speech(word)
    return bool(tags) and tags <= {ADV}


def is_auxiliary(word: str) -> bool:
    """ "should", "must", "can", "is": never a target, and the subject ends before one."""
    return AUX in parts_of_speech(word)
