"""Offline CLIP byte-pair-encoding tokenizer, id-for-id compatible with MineCLIP.

MineCLIP's text tower was trained on OpenAI CLIP's BPE ids, so any drift in cleaning, splitting
or merging silently changes every text embedding. This rebuilds that tokenizer from the packaged
vocabulary file, so turning a prompt into ids needs neither the network nor open_clip.

Example:
    >>> tok = get_tokenizer()
    >>> tok.encode("a photo of a cow.")
    [320, 1125, 539, 320, 9706, 269]
    >>> tok.tokenize(["a photo of a cow."])[0, :8].tolist()
    [49406, 320, 1125, 539, 320, 9706, 269, 49407]
"""

from __future__ import annotations

import functools
import gzip
import html
import importlib.resources
import itertools
from collections.abc import Iterable, Sequence

import ftfy
import regex
import torch

from ..errors import InvalidInputError

SOT_ID = 49406
EOT_ID = 49407
VOCAB_SIZE = 49408
CONTEXT_LENGTH = 77
_SOT, _EOT, _EOW = "<|startoftext|>", "<|endoftext|>", "</w>"
_NUM_MERGES = VOCAB_SIZE - 256 * 2 - 2
_PRETOKEN = regex.compile(
    r"<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+",
    regex.IGNORECASE,
)
_WHITESPACE = regex.compile(r"\s+")


def _byte_to_unicode() -> dict[int, str]:
    """Map every byte to a printable character, so BPE never has to merge raw control bytes.

    Bytes that already print (``!``..``~``, ``¡``..``¬``, ``®``..``ÿ``) map to themselves; the
    rest are shifted, in order, onto code points from 256 up. This is CLIP's fixed convention,
    and the dict's order (printable bytes first, then shifted ones) gives the first 256 ids.
    """
    keep = [*range(ord("!"), ord("~") + 1), *range(ord("¡"), ord("¬") + 1)]
    keep += range(ord("®"), ord("ÿ") + 1)
    table = {b: chr(b) for b in keep}
    shifted = [b for b in range(256) if b not in table]
    table.update({b: chr(256 + n) for n, b in enumerate(shifted)})
    return table


def _clean(text: str) -> str:
    """Undo mojibake and HTML escapes, collapse whitespace and lowercase, exactly like CLIP."""
    text = html.unescape(html.unescape(ftfy.fix_text(text))).strip()
    return _WHITESPACE.sub(" ", text).strip().lower()


class ClipTokenizer:
    """CLIP's lowercase BPE tokenizer (49408 ids), loaded from the packaged merges file.

    Building it parses ~49k merges (a noticeable pause), so use :func:`get_tokenizer` for the
    shared instance. The BPE of each distinct word is memoised in a bounded LRU cache, because
    prompt ensembles (vocabulary word x template) repeat the same few words thousands of times.
    """

    def __init__(self, cache_size: int = 65536) -> None:
        resource = importlib.resources.files("reward_service") / "data/bpe_simple_vocab_16e6.txt.gz"
        lines = gzip.decompress(resource.read_bytes()).decode("utf-8").split("\n")
        merges = [tuple(line.split()) for line in lines[1 : _NUM_MERGES + 1]]
        self._byte_encoder = _byte_to_unicode()
        self._byte_decoder = {c: b for b, c in self._byte_encoder.items()}
        chars = list(self._byte_encoder.values())
        vocab = chars + [c + _EOW for c in chars] + ["".join(m) for m in merges] + [_SOT, _EOT]
        self._vocab = vocab
        self._encoder = {token: i for i, token in enumerate(vocab)}
        self._ranks = {pair: rank for rank, pair in enumerate(merges)}
        self._bpe_cached = functools.lru_cache(maxsize=cache_size)(self._bpe)
        if len(vocab) != VOCAB_SIZE or self._encoder[_SOT] != SOT_ID:
            raise RuntimeError(f"corrupt BPE vocabulary: {len(vocab)} tokens")

    def _bpe(self, word: str) -> tuple[int, ...]:
        """Greedily apply the lowest-ranked merge until none applies; return the part ids."""
        if word in (_SOT, _EOT):
            return (self._encoder[word],)
        parts = [*word[:-1], word[-1] + _EOW]
        while len(parts) > 1:
            pairs = set(itertools.pairwise(parts))
            best = min(pairs, key=lambda p: self._ranks.get(p, _NUM_MERGES))
            if best not in self._ranks:
                break
            merged, i = [], 0
            while i < len(parts):  # left to right, non-overlapping: "a a a" -> "aa a"
                step = 2 if tuple(parts[i : i + 2]) == best else 1
                merged.append("".join(parts[i : i + step]))
                i += step
            parts = merged
        return tuple(self._encoder[p] for p in parts)

    def encode(self, text: str) -> list[int]:
        """Return the raw BPE ids of ``text`` (no start/end tokens, no truncation).

        Raises:
            InvalidInputError: ``text`` is not a string.
        """
        if not isinstance(text, str):
            raise InvalidInputError(f"text must be a str, got {type(text).__name__}")
        ids: list[int] = []
        for word in _PRETOKEN.findall(_clean(text)):
            byte_word = "".join(self._byte_encoder[b] for b in word.encode("utf-8"))
            ids.extend(self._bpe_cached(byte_word))
        return ids

    def tokenize(self, texts: Sequence[str], context_length: int = CONTEXT_LENGTH) -> torch.Tensor:
        """Encode a batch in MineCLIP's layout: ``[SOT] + bpe[:L-2] + [EOT]``, zero-padded.

        Truncating the BPE (not the framed sequence) keeps EOT in every row, which matters
        because the text tower pools the feature at the EOT position (the row's argmax).

        Returns:
            int64 tensor of shape ``[len(texts), context_length]``.

        Raises:
            InvalidInputError: ``texts`` is a bare string, an item is not a string, or
                ``context_length`` leaves no room for SOT and EOT.
        """
        if isinstance(texts, str):
            raise InvalidInputError("texts must be a sequence of strings, not a single str")
        if context_length < 2:
            raise InvalidInputError(f"context_length must be >= 2, got {context_length}")
        out = torch.zeros((len(texts), context_length), dtype=torch.int64)
        for row, text in enumerate(texts):
            if not isinstance(text, str):
                kind = type(text).__name__
                raise InvalidInputError(
                    f"texts[{row}] must be a str, got {kind}", details={"index": row}
                )
            ids = [SOT_ID, *self.encode(text)[: context_length - 2], EOT_ID]
            out[row, : len(ids)] = torch.tensor(ids, dtype=torch.int64)
        return out

    def decode(self, ids: Iterable[int] | torch.Tensor) -> str:
        """Turn ids back into (cleaned) text; SOT is dropped and decoding stops at EOT.

        Stopping at EOT lets a padded row from :meth:`tokenize` decode without its zero padding
        (id 0 is a real token, ``!``), so ``decode(tokenize([t])[0])`` round-trips.
        """
        tokens: list[str] = []
        for i in ids.tolist() if isinstance(ids, torch.Tensor) else ids:
            if i == EOT_ID:
                break
            if not 0 <= i < VOCAB_SIZE:
                raise InvalidInputError(f"token id {i} is outside [0, {VOCAB_SIZE})")
            if i != SOT_ID:
                tokens.append(self._vocab[int(i)])
        raw = bytearray(self._byte_decoder[c] for c in "".join(tokens))
        return raw.decode("utf-8", errors="replace").replace(_EOW, " ").strip()


@functools.cache
def get_tokenizer() -> ClipTokenizer:
    """Return the process-wide tokenizer, built on first use (loading is slow)."""
    return ClipTokenizer()
