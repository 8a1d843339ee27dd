"""The wire schema and the CLI state the domain's facts (reward_service.options), not their own.

Options, kernels, defaults, word limits and weights kinds are defined once, in the domain; a
second spelling in the schema or the CLI is what drifted before (issue 14).
"""

from __future__ import annotations

import dataclasses
import typing

import pytest

from reward_service.api.schemas import (
    ModelInfoResponse,
    ModelStamp,
    RewardOptionsModel,
    RewardsTask,
)
from reward_service.cli import build_parser
from reward_service.options import (
    KERNELS,
    MAX_EXTRA_WORDS,
    MAX_TOP_WORDS,
    MAX_VOCABULARY_WORDS,
    MAX_WORD_CHARS,
    REWARD_OPTION_DEFAULTS,
    REWARD_OPTION_NAMES,
    WEIGHTS_KINDS,
    RewardOptions,
)

WIRE_ONLY_OPTIONS = ("return_maps", "return_embeddings", "top_words")


def _literal_values(annotation: typing.Any) -> tuple[typing.Any, ...]:
    assert typing.get_origin(annotation) is typing.Literal, annotation
    return typing.get_args(annotation)


def test_schema_options_are_the_domain_options_with_their_defaults() -> None:
    fields = RewardOptionsModel.model_fields
    assert tuple(fields) == (*REWARD_OPTION_NAMES, *WIRE_ONLY_OPTIONS)
    defaults = RewardOptionsModel().model_dump()
    for name in REWARD_OPTION_NAMES:
        expected = REWARD_OPTION_DEFAULTS[name]
        got = defaults[name]
        assert (tuple(got) if isinstance(got, list) else got) == expected, name


def test_schema_kernels_limits_and_weights_kinds_are_the_domain_ones() -> None:
    assert _literal_values(RewardOptionsModel.model_fields["kernel"].annotation) == KERNELS
    schema = RewardOptionsModel.model_json_schema()["properties"]
    assert schema["vocabulary"]["anyOf"][0]["maxItems"] == MAX_VOCABULARY_WORDS
    assert schema["extra_words"]["maxItems"] == MAX_EXTRA_WORDS
    assert (schema["top_words"]["minimum"], schema["top_words"]["maximum"]) == (0, MAX_TOP_WORDS)
    assert RewardsTask.model_json_schema()["properties"]["target"]["anyOf"][0]["maxLength"] == (
        MAX_WORD_CHARS
    )
    for model in (ModelStamp, ModelInfoResponse):
        assert _literal_values(model.model_fields["weights"].annotation) == WEIGHTS_KINDS


def test_cli_score_flags_are_the_domain_options(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    base = ["score", "frame.png", "--target", "cow"]
    args = vars(parser.parse_args(base))
    for option in dataclasses.fields(RewardOptions):
        assert option.name in args and args[option.name] == option.default, option.name
    for kernel in KERNELS:
        assert parser.parse_args([*base, "--kernel", kernel]).kernel == kernel
    words = parser.parse_args([*base, "--extra-words", "mooshroom", "cave spider"])
    assert words.extra_words == ["mooshroom", "cave spider"]
    with pytest.raises(SystemExit):
        parser.parse_args(["score", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"(one of: {', '.join(KERNELS)})" in help_text
