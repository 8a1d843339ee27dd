"""The offline CLIP tokenizer must reproduce the official MineCLIP token ids exactly."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from reward_service.errors import InvalidInputError
from reward_service.models.tokenizer import (
    CONTEXT_LENGTH,
    EOT_ID,
    SOT_ID,
    VOCAB_SIZE,
    ClipTokenizer,
    get_tokenizer,
)

GOLDEN_DIR = Path(__file__).parent / "data" / "mineclip_reference"


def _as_list(value: object) -> list:
    """golden.json may hold lists or their ``repr``; accept both."""
    return ast.literal_eval(value) if isinstance(value, str) else list(value)


@pytest.fixture(scope="module")
def golden() -> tuple[dict, np.lib.npyio.NpzFile]:
    meta = json.loads((GOLDEN_DIR / "golden.json").read_text())
    with np.load(GOLDEN_DIR / "golden.npz") as arrays:
        wanted = ("text_prompt_token_ids", "clip0_token_ids", "clip1_token_ids")
        ids = {k: arrays[k] for k in (*wanted, "vocab_template_token_ids")}
    return meta, ids


@pytest.fixture(scope="module")
def tok() -> ClipTokenizer:
    return get_tokenizer()


def test_tokenizer_constants_and_singleton(tok: ClipTokenizer) -> None:
    assert (SOT_ID, EOT_ID, VOCAB_SIZE, CONTEXT_LENGTH) == (49406, 49407, 49408, 77)
    assert get_tokenizer() is tok
    assert tok.decode([SOT_ID, EOT_ID]) == ""
    with pytest.raises(InvalidInputError):
        tok.decode([VOCAB_SIZE])


def test_tokenizer_example_prompt(tok: ClipTokenizer) -> None:
    ids = tok.tokenize(["a photo of a cow."])
    assert ids.dtype == torch.int64 and ids.shape == (1, 77)
    assert ids[0, :8].tolist() == [49406, 320, 1125, 539, 320, 9706, 269, 49407]
    assert not ids[0, 8:].any()
    assert tok.encode("a photo of a cow.") == [320, 1125, 539, 320, 9706, 269]


def test_tokenizer_matches_golden_text_prompts(tok: ClipTokenizer, golden) -> None:
    meta, ids = golden
    prompts = _as_list(meta["text_prompts"])
    assert len(prompts) == 35
    np.testing.assert_array_equal(tok.tokenize(prompts).numpy(), ids["text_prompt_token_ids"])


@pytest.mark.parametrize("clip", [0, 1])
def test_tokenizer_matches_golden_clip_prompts(tok: ClipTokenizer, golden, clip: int) -> None:
    meta, ids = golden
    clips, negatives = _as_list(meta["clips"]), _as_list(meta["negative_prompts"])
    got = tok.tokenize([clips[clip]["prompt"], *negatives])
    np.testing.assert_array_equal(got.numpy(), ids[f"clip{clip}_token_ids"])


def test_tokenizer_matches_golden_vocab_templates(tok: ClipTokenizer, golden) -> None:
    meta, ids = golden
    vocab, templates = _as_list(meta["vocab"]), _as_list(meta["templates"])
    assert (len(vocab), len(templates)) == (67, 85)
    prompts = [t.format(w) for w in vocab for t in templates]
    got = tok.tokenize(prompts).reshape(len(vocab), len(templates), CONTEXT_LENGTH)
    np.testing.assert_array_equal(got.numpy(), ids["vocab_template_token_ids"])


def test_tokenizer_eot_is_row_argmax(tok: ClipTokenizer, golden) -> None:
    ids = tok.tokenize(_as_list(golden[0]["text_prompts"]))
    eot_pos = ids.argmax(dim=-1)
    assert (ids[torch.arange(len(ids)), eot_pos] == EOT_ID).all()
    assert ((ids == EOT_ID).sum(dim=-1) == 1).all()


def test_tokenizer_truncates_to_75_bpe_tokens(tok: ClipTokenizer) -> None:
    text = " ".join(["diamond sword"] * 60)
    assert len(tok.encode(text)) > 75
    row = tok.tokenize([text])[0]
    assert row[0] == SOT_ID and row[76] == EOT_ID
    assert row[1:76].tolist() == tok.encode(text)[:75]
    assert tok.tokenize([text], context_length=10)[0, -1] == EOT_ID


def test_tokenizer_cleans_whitespace_case_and_html(tok: ClipTokenizer) -> None:
    assert tok.encode("  Hunt   a\tCOW\n in PLAINS ") == tok.encode("hunt a cow in plains")
    assert tok.encode("fish &amp;amp; chips") == tok.encode("fish & chips")


def test_tokenizer_decode_round_trip(tok: ClipTokenizer) -> None:
    text = "obtain milk from a cow in plains with an empty bucket"
    assert tok.decode(tok.encode(text)) == text
    assert tok.decode(tok.tokenize([text])[0]) == text
    odd = "Crème brûlée, 42 🐄's!"
    assert tok.encode(tok.decode(tok.encode(odd))) == tok.encode(odd)


def test_tokenizer_empty_batch_and_bad_items(tok: ClipTokenizer) -> None:
    assert tok.tokenize([]).shape == (0, 77)
    assert tok.tokenize([""])[0, :2].tolist() == [SOT_ID, EOT_ID]
    with pytest.raises(InvalidInputError, match=r"texts\[1\]") as info:
        tok.tokenize(["cow", 3])  # type: ignore[list-item]
    assert info.value.details == {"index": 1}
    with pytest.raises(InvalidInputError):
        tok.tokenize("cow")
