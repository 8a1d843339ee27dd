"""The domain facts of ``reward_service.options``: one spelling of words and targets, the option
names and defaults, the kernels and the device/precision rules."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from reward_service.errors import InvalidInputError, UnknownOptionError
from reward_service.options import (
    KERNELS,
    MAX_EXTRA_WORDS,
    MAX_WORD_CHARS,
    REWARD_OPTION_DEFAULTS,
    REWARD_OPTION_NAMES,
    RewardOptions,
    check_precision,
    normalize_word,
)
from reward_service.rewards.focal import focal_kernel
from reward_service.targets import TargetResolver


@pytest.mark.parametrize(
    ("given", "expected"),
    [("Zombie_Pigman", "zombie pigman"), ("  iron   ORE ", "iron ore"), ("cow", "cow")],
)
def test_options_normalize_word_is_the_resolvers_spelling(given: str, expected: str) -> None:
    assert normalize_word(given) == expected
    assert TargetResolver().resolve(target=given).target == expected


def test_options_engine_targets_are_spelled_like_resolved_targets(tiny_engine) -> None:
    frames = np.zeros((1, 160, 256, 3), dtype=np.uint8)
    explicit = tiny_engine.rewards(frames, targets="Zombie_Pigman", vocabulary=["cow"])
    assert explicit.targets == [tiny_engine.resolver.resolve(target="Zombie_Pigman").target]
    # A vocabulary word of another spelling is the same word: no third column in the softmax.
    listed = tiny_engine.rewards(
        frames, targets="zombie pigman", vocabulary=["cow", "Zombie_Pigman"]
    )
    np.testing.assert_array_equal(listed.maps, explicit.maps)


@pytest.mark.parametrize("bad", ["", "   ", "_", 3, "x" * (MAX_WORD_CHARS + 1)])
def test_options_normalize_word_refuses_bad_words(bad: object) -> None:
    with pytest.raises(InvalidInputError):
        normalize_word(bad)


def test_options_names_and_defaults_are_the_dataclass_fields() -> None:
    assert REWARD_OPTION_NAMES == (
        "kernel",
        "argmax_mask",
        "binarize",
        "denoise",
        "vocabulary",
        "extra_words",
    )
    assert dataclasses.asdict(RewardOptions()) == REWARD_OPTION_DEFAULTS


def test_options_every_listed_kernel_is_defined_and_others_are_refused() -> None:
    for name in KERNELS:
        assert focal_kernel(name).shape == (10, 16)
        RewardOptions(kernel=name)  # type: ignore[arg-type]
    with pytest.raises(UnknownOptionError, match="gaussian_thin") as info:
        RewardOptions(kernel="box")  # type: ignore[arg-type]
    assert info.value.details["allowed"] == list(KERNELS)


def test_options_extra_words_limit() -> None:
    RewardOptions(extra_words=tuple(f"w{i}" for i in range(MAX_EXTRA_WORDS)))
    with pytest.raises(InvalidInputError, match=str(MAX_EXTRA_WORDS)):
        RewardOptions(extra_words=tuple(f"w{i}" for i in range(MAX_EXTRA_WORDS + 1)))


def test_options_check_precision_rules() -> None:
    check_precision("cpu", "bfloat16")
    check_precision("cuda", "float16")
    with pytest.raises(InvalidInputError, match="float16"):
        check_precision("cpu", "float16")
    with pytest.raises(UnknownOptionError, match="float64"):
        check_precision("cpu", "float64")
    with pytest.raises(UnknownOptionError, match="mps"):
        check_precision("mps", "float32")
