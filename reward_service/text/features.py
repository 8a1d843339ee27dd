"""Text features: what the vocabulary words and prompts of a request look like to the model.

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
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .cache import TextFeatureCache

__all__ = ["TextFeatures", "cache_namespace", "ensemble_feature", "ensemble_mean"]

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
    ) -> None:
        self._encode_texts = encode_texts
        self.templates = tuple(templates)
        self.progress = progress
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

    def prompt_features(self, prompts: Sequence[str]) -> np.ndarray:
        """Raw embeddings of ``prompts``: float32 [P, E]."""
        return self.prompts.features(prompts)

    def uncached_prompts(self, prompts: Iterable[str]) -> list[str]:
        """The prompts whose embeddings must still be computed (one text forward each)."""
        return [p for p in dict.fromkeys(prompts) if not self.prompts.cached(p)]

    def cache_prompt(self, prompt: str) -> None:
        """Compute (or read from disk) one prompt's embedding into the cache."""
        self.prompts.feature(prompt)
