"""The wire schema and the CLI state the domain's facts (reward_service.options), not their own.

Options, kernels, defaults, word limits and weights kinds are defined once, in the domain; a
second spelling in the schema or the CLI is what drifted before (issue 14).
"""

from __future__ import annotations

import dataclasses
import typing

import pytest
import yaml

from reward_service.api.schemas import (
    MineclipRewardsRequest,
    ModelInfoResponse,
    ModelStamp,
    RewardOptionsModel,
    RewardsTask,
    TargetsRequest,
    VisualizeRequest,
)
from reward_service.cli import build_parser
from reward_service.options import (
    KERNELS,
    MAX_EXTRA_WORDS,
    MAX_INSTRUCTION_CHARS,
    MAX_TOP_WORDS,
    MAX_VIDEO_WINDOWS,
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


def test_schema_instruction_and_window_limits_are_the_domain_ones() -> None:
    task = RewardsTask.model_json_schema()["properties"]
    assert task["instruction"]["anyOf"][0]["maxLength"] == MAX_INSTRUCTION_CHARS
    assert task["instructions"]["anyOf"][0]["items"]["maxLength"] == MAX_INSTRUCTION_CHARS
    assert TargetsRequest.model_json_schema()["properties"]["instruction"]["maxLength"] == (
        MAX_INSTRUCTION_CHARS
    )
    visualize = VisualizeRequest.model_json_schema()["properties"]["instruction"]
    assert visualize["anyOf"][0]["maxLength"] == MAX_INSTRUCTION_CHARS
    video = MineclipRewardsRequest.model_json_schema()["properties"]
    assert video["prompt"]["maxLength"] == MAX_INSTRUCTION_CHARS
    assert video["negative_prompts"]["anyOf"][0]["items"]["maxLength"] == MAX_INSTRUCTION_CHARS
    assert video["embeddings"]["maxItems"] == MAX_VIDEO_WINDOWS


# One model's facts spelled into the contract: MineCLIP's grid, width, vocabulary, negatives and
# window, its 160×256 input.
MODEL_FACTS = ("10×16", "10x16", "512-d", "[512]", "66 ", "31 ", "T ≤ 32", "160×256", "320x512")


def test_schema_descriptions_are_backend_neutral() -> None:
    """The wire docs hold for every backend: a model's own facts are /v1/model's (its grid,
    embed_dim, input_size), not numbers of MineCLIP's in a description (examples may show
    MineCLIP's values: they are examples)."""
    from reward_service.cli import openapi_yaml

    spec = yaml.safe_load(openapi_yaml())
    descriptions: list[str] = [spec["info"]["description"]]

    def collect(node: typing.Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if key == "description" and isinstance(value, str):
                    descriptions.append(value)
                elif key not in ("examples", "example"):
                    collect(value)
        elif isinstance(node, list):
            for value in node:
                collect(value)

    collect(spec)
    found = [(fact, text) for text in descriptions for fact in MODEL_FACTS if fact in text]
    assert not found, found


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
