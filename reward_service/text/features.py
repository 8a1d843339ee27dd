"""Text features: what the vocabulary words and prompts of a request look like to the model.

:class:`TextFeatures` is the engine's whole text side (``engine.text``): which words a target
competes with (its vocabulary), their features, and the prompts of the video reward.

Two kinds, each cached in memory and on disk (:class:`~reward_service.text.cache.TextFeatureCache`)
under a namespace of the weights and templates:

* **words** — COPL's prompt ensemble: every template with the word through the text tower, each
  embedding normalised, averaged, renormalised (float32 [E], unit). Confidence maps compare
  patches with these.
* **prompts** — one raw (unnormalised) text embedding per prompt, as MineCLIP's video reward head
  takes it.

A new word costs a whole ensemble (one text forward of every template), so the service bounds how
many one request may add (:meth:`TextFeatures.uncached_words` + :meth:`TextFeatures.cache_word`)
and this class bounds how many run at once.
"""

from __future__ import annotations

import hashlib
import re
import sys
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import InvalidInputError, UnknownOptionError
from ..options import DEFAULT_CACHE_DIR, MAX_INSTRUCTION_CHARS, RewardOptions
from .cache import TextFeatureCache
from .vocabulary import build_vocabulary

__all__ = [
    "DEFAULT_TEXT_CACHE_DIR",
    "TextFeatures",
    "cache_namespace",
    "ensemble_feature",
    "ensemble_mean",
    "normalize_prompt",
]

DEFAULT_TEXT_CACHE_DIR = DEFAULT_CACHE_DIR / "text"
"""Where in-process engines keep text features by default: the server's location too."""

EncodeTexts = Callable[[Sequence[str]], torch.Tensor]
"""Prompts → raw float32 [P, E] (a backend's ``encode_texts``)."""


def ensemble_feature(encode_texts: EncodeTexts, templates: Sequence[str], word: str) -> np.ndarray:
    """COPL's prompt ensemble of ``word``: normalise each template's embedding, average,
    renormalise → float32 [E], unit length."""
    embeddings = encode_texts([t.format(word) for t in templates]).float()  # [T, E]
    return ensemble_mean(embeddings).cpu().numpy()


def ensemble_mean(embeddings: torch.Tensor) -> torch.Tensor:
    """Raw embeddings of one word's prompts [..., T, E] → its unit ensemble feature [..., E].

    The one definition of the ensemble, as a differentiable torch function: the grounding
    trainer (:mod:`reward_service.grounding.train`) trains the text tower through it."""
    return F.normalize(F.normalize(embeddings, dim=-1).mean(dim=-2), dim=-1)


def cache_namespace(fingerprint: str, model_name: str, templates: Sequence[str]) -> str:
    """The disk namespace of one model's text features: readable prefix + digest of everything
    the features depend on (weights, architecture, templates), so no two models share files."""
    digest = hashlib.sha256("\n".join([fingerprint, model_name, *templates]).encode()).hexdigest()
    slug = re.sub(r"[^A-Za-z0-9]+", "-", fingerprint).strip("-")[:48]
    return f"{slug}-{digest[:16]}"


class TextFeatures:
    """Word and prompt features of one model, computed once.

    Args:
        encode_texts: the backend's text tower (prompts → raw [P, E]).
        templates: the prompt-ensemble templates (one ``{}`` each).
        namespace: see :func:`cache_namespace`.
        cache_dir: directory of the disk caches, or ``None`` for memory only.
        cache_size: memory LRU bound of each cache (entries).
        max_disk_bytes: disk bound of each cache (``None`` = unbounded).
        max_concurrent_encodes: word ensembles computed at once (each is a large text batch).
        progress: show a progress bar on stderr when several words are computed at once (an
            in-process user's first call computes the whole default vocabulary).
        default_vocabulary: the words a target competes with unless a request gives its own.
        negative_prompts: the video reward's default competing prompts; ``None``: the model has
            no video reward.
        model: the model's name, for errors.
    """

    def __init__(
        self,
        encode_texts: EncodeTexts,
        templates: Sequence[str],
        namespace: str,
        *,
        cache_dir: Path | None = None,
        cache_size: int = 4096,
        max_disk_bytes: int | None = None,
        max_concurrent_encodes: int = 2,
        progress: bool = False,
        default_vocabulary: Sequence[str] = (),
        negative_prompts: Sequence[str] | None = None,
        model: str = "this",
    ) -> None:
        self._encode_texts = encode_texts
        self.templates = tuple(templates)
        self.progress = progress
        self.default_vocabulary = tuple(default_vocabulary)
        self.negative_prompts = None if negative_prompts is None else tuple(negative_prompts)
        self.model = model
        self._encode_slots = threading.BoundedSemaphore(max_concurrent_encodes)
        self.words = TextFeatureCache(
            self._encode_word,
            f"{namespace}/words",
            cache_dir,
            cache_size,
            max_disk_bytes=max_disk_bytes,
        )
        self.prompts = TextFeatureCache(
            self._encode_prompt,
            f"{namespace}/prompts",
            cache_dir,
            cache_size,
            max_disk_bytes=max_disk_bytes,
        )

    def _encode_word(self, word: str) -> np.ndarray:
        with self._encode_slots:
            return ensemble_feature(self._encode_texts, self.templates, word)

    def _encode_prompt(self, prompt: str) -> np.ndarray:
        return self._encode_texts([prompt])[0].float().cpu().numpy()

    def warm_up(
        self, *, progress: bool = False, on_progress: Callable[[int, int], None] | None = None
    ) -> None:
        """Compute (or read from disk) the default vocabulary's words and the negative prompts.

        Args:
            progress: a progress bar on stderr.
            on_progress: called ``(done, total)`` words, first with ``done=0``.
        """
        vocabulary = self.default_vocabulary
        words: Sequence[str] | Iterator[str] = vocabulary
        if progress:
            from tqdm import tqdm

            words = tqdm(words, desc="text ensemble", unit="word")
        if on_progress is not None:
            on_progress(0, len(vocabulary))
        for done, word in enumerate(words, start=1):
            self.cache_word(word)
            if on_progress is not None:
                on_progress(done, len(vocabulary))
        if self.negative_prompts is not None:
            self.prompt_features(self.negative_prompts)

    # ------------------------------------------------------------------- vocabulary

    def vocabulary(self, target: str, options: RewardOptions) -> tuple[str, ...]:
        """The words ``target`` competes with under ``options`` (the target among them)."""
        base = self.default_vocabulary if options.vocabulary is None else options.vocabulary
        return build_vocabulary(target, base, options.extra_words)

    def vocabulary_words(self, targets: Sequence[str], options: RewardOptions) -> list[str]:
        """Every word scoring these targets needs features of, once each."""
        words: dict[str, None] = {}
        for target in dict.fromkeys(targets):
            words.update(dict.fromkeys(self.vocabulary(target, options)))
        return list(words)

    # ------------------------------------------------------------------------ words

    def vocabulary_features(self, words: Sequence[str]) -> torch.Tensor:
        """Normalised ensemble features of ``words``: float32 [V, E]."""
        if self.progress:
            self.cache_words(self.uncached_words(words))
        return torch.from_numpy(self.words.features(words))

    def uncached_words(self, words: Iterable[str]) -> list[str]:
        """The words whose features must still be computed (a prompt ensemble each), once each."""
        return [word for word in dict.fromkeys(words) if not self.words.cached(word)]

    def cache_word(self, word: str) -> None:
        """Compute (or read from disk) one word's feature into the cache."""
        self.words.feature(word)

    def cache_words(self, words: Sequence[str], *, desc: str = "text ensemble") -> None:
        """Compute several words' features, with a progress bar when :attr:`progress` is on."""
        iterator: Iterable[str] = words
        if self.progress and len(words) > 1:
            from tqdm import tqdm

            iterator = tqdm(words, desc=desc, unit="word", file=sys.stderr, leave=False)
        for word in iterator:
            self.words.feature(word)

    # ---------------------------------------------------------------------- prompts

    def video_prompts(self, prompt: str, negatives: Sequence[str] | None = None) -> list[str]:
        """The normalised prompts of a video reward: the task's, then the negatives (default:
        the model's own).

        Raises:
            UnknownOptionError: no negatives given and the model has no video reward.
        """
        if negatives is None:
            if self.negative_prompts is None:
                raise UnknownOptionError(
                    f"the {self.model} backend has no video reward (MineCLIP has)"
                )
            negatives = self.negative_prompts
        return [normalize_prompt(prompt), *(normalize_prompt(p) for p in negatives)]

    def prompt_features(self, prompts: Sequence[str]) -> np.ndarray:
        """Raw embeddings of ``prompts``: float32 [P, E]."""
        return self.prompts.features(prompts)

    def uncached_prompts(self, prompts: Iterable[str]) -> list[str]:
        """The prompts whose embeddings must still be computed (one text forward each)."""
        return [p for p in dict.fromkeys(prompts) if not self.prompts.cached(p)]

    def cache_prompt(self, prompt: str) -> None:
        """Compute (or read from disk) one prompt's embedding into the cache."""
        self.prompts.feature(prompt)


def normalize_prompt(prompt: object) -> str:
    """A non-empty prompt of reasonable length (the tokenizer truncates at 75 tokens anyway)."""
    if not isinstance(prompt, str) or not prompt.strip():
        raise InvalidInputError("prompts must be non-empty strings")
    if len(prompt) > MAX_INSTRUCTION_CHARS:
        raise InvalidInputError(f"prompts are limited to {MAX_INSTRUCTION_CHARS} characters")
    return " ".join(prompt.split())
