"""Wire schemas of the v1 contract (JSON; the msgpack form carries the same fields).

Names follow ``<Operation>Request`` / ``<Operation>Response``. Fields are only ever added, never
renamed: clients in other languages rely on them. Every list has a ``max_length`` (the ceilings in
:mod:`reward_service.options`), so validation stops at the first item past it; the configured,
lower limits are checked once the bounded list is parsed. The descriptions hold for every backend:
a model's own facts (its grid, ``embed_dim``, input size, vocabulary) are ``GET /v1/model``'s.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..backends.registry import BACKENDS
from ..options import (
    MAX_EMBED_DIM,
    MAX_EXTRA_WORDS,
    MAX_FRAMES_CEILING,
    MAX_INSTRUCTION_CHARS,
    MAX_NEGATIVE_PROMPTS,
    MAX_TOP_WORDS,
    MAX_VIDEO_WINDOWS,
    MAX_VOCABULARY_WORDS,
    MAX_WINDOW_FRAMES,
    MAX_WORD_CHARS,
    KernelName,
    RewardOptions,
    WeightsKind,
)
from ..targets import Resolver as ResolverName
from ..targets import Source as ResolutionSource

_DEFAULTS = RewardOptions()  # the scoring options' defaults, defined in the domain

SYNTHETIC_WARNING = (
    "SYNTHETIC WEIGHTS: this model is untrained; its maps and rewards are meaningless noise"
)


class FrameModel(BaseModel):
    """One frame: exactly one of ``png``, ``jpeg`` (base64 files) or ``raw`` (base64 RGB bytes)."""

    model_config = ConfigDict(extra="forbid")

    png: str | None = Field(
        None, description="base64 PNG file (RGB or gray), or a data URI data:image/png;base64,..."
    )
    jpeg: str | None = Field(
        None, description="base64 JPEG file, or a data URI data:image/jpeg;base64,..."
    )
    raw: str | None = Field(None, description="base64 of H×W×3 uint8 RGB bytes, row-major")
    shape: list[int] | None = Field(
        None, description="[H, W, 3] for raw frames", examples=[[160, 256, 3]], max_length=4
    )

    @model_validator(mode="after")
    def _one_encoding(self) -> FrameModel:
        given = [name for name in ("png", "jpeg", "raw") if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError("each frame needs exactly one of png, jpeg or raw")
        if (self.raw is not None) != (self.shape is not None):
            raise ValueError("shape is required with raw frames and only allowed with them")
        return self


class RewardOptionsModel(BaseModel):
    """How confidence maps become rewards (COPL's ``--ir_*`` flags) and what to return."""

    # The scoring fields are reward_service.options.RewardOptions's: its names, kernels and
    # defaults (tests/contract/test_schema_facts.py keeps them equal); return_* are the wire's.

    model_config = ConfigDict(extra="forbid")

    kernel: KernelName = Field(
        _DEFAULTS.kernel, description="focal kernel; gaussian σ=(W/3,H/3) is COPL's default"
    )
    argmax_mask: bool = Field(
        _DEFAULTS.argmax_mask, description="count only patches where the target wins"
    )
    binarize: Annotated[float, Field(ge=0.0, lt=1.0)] | None = Field(
        _DEFAULTS.binarize,
        description="threshold: above → 1, below → 0 (COPL hunt: 0.2 with argmax_mask)",
    )
    denoise: Annotated[float, Field(ge=0.0, le=1.0)] | None = Field(
        _DEFAULTS.denoise,
        description="prompt-denoising threshold (COPL default 0.5); null = off",
    )
    vocabulary: list[str] | None = Field(
        None,
        description="replaces the backend's default words the target competes with "
        "(vocabulary_size of /v1/model)",
        max_length=MAX_VOCABULARY_WORDS,
    )
    extra_words: list[str] = Field(default_factory=list, max_length=MAX_EXTRA_WORDS)
    return_maps: bool = Field(
        True, description="include the confidence maps (the grid of /v1/model: rows × cols)"
    )
    return_embeddings: bool = Field(
        False, description="include the CLS image embeddings (embed_dim of /v1/model)"
    )
    top_words: int = Field(
        0,
        ge=0,
        le=MAX_TOP_WORDS,
        description="include each patch's this many most likely vocabulary words (the "
        "target's competitors, from the softmax that makes the map); 0 = none",
    )


class RewardsTask(BaseModel):
    """What to look for (exactly one of instruction(s) / target(s)) and how to score it.

    The msgpack form validates this part with the same model; its frames travel as raw bytes.
    """

    model_config = ConfigDict(extra="forbid")

    instruction: str | None = Field(None, max_length=MAX_INSTRUCTION_CHARS, examples=["hunt a cow"])
    instructions: list[Annotated[str, Field(max_length=MAX_INSTRUCTION_CHARS)]] | None = Field(
        None, max_length=MAX_FRAMES_CEILING
    )
    target: str | None = Field(None, max_length=MAX_WORD_CHARS, examples=["cow"])
    targets: list[Annotated[str, Field(max_length=MAX_WORD_CHARS)]] | None = Field(
        None, max_length=MAX_FRAMES_CEILING
    )
    options: RewardOptionsModel = Field(default_factory=RewardOptionsModel)

    @model_validator(mode="after")
    def _one_task(self) -> RewardsTask:
        given = [
            name
            for name in ("instruction", "instructions", "target", "targets")
            if getattr(self, name) is not None
        ]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of instruction, instructions, target, targets "
                f"(got {', '.join(given) or 'none'})"
            )
        return self


class RewardsRequest(RewardsTask):
    """Frames and what to look for (JSON form)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "frames": [{"raw": "<base64 of 160*256*3 bytes>", "shape": [160, 256, 3]}],
                    "instruction": "hunt a cow",
                    "options": {"kernel": "gaussian", "return_maps": True},
                }
            ]
        },
    )

    frames: list[FrameModel] = Field(
        ..., min_length=1, max_length=MAX_FRAMES_CEILING, description="frames, in order"
    )


class ModelStamp(BaseModel):
    """Which weights produced a response; ``synthetic`` true = untrained, not a real reward."""

    # The client decodes it as reward_client.ModelSummary (a server schema of that name was a
    # different thing from the client's class).

    name: str
    fingerprint: str
    weights: WeightsKind
    synthetic: bool


class TopWordsModel(BaseModel):
    """A frame's most likely words per patch (``options.top_words`` = k)."""

    words: list[str] = Field(
        ..., description="the words that rank in some patch's top k, in vocabulary order"
    )
    indices: list[list[list[int]]] = Field(
        ..., description="[rows][cols][k] positions in words, most likely first"
    )
    probs: list[list[list[float]]] = Field(
        ..., description="[rows][cols][k] their probabilities, descending"
    )


class RewardResultModel(BaseModel):
    reward: float = Field(..., description="focal reward of the frame")
    target: str = Field(..., description="the object the map is about")
    map: list[list[float]] | None = Field(
        None, description="target probabilities, [rows][cols] (the grid of /v1/model)"
    )
    embedding: list[float] | None = Field(
        None, description="CLS image embedding, [embed_dim] (of /v1/model)"
    )
    top_words: TopWordsModel | None = Field(
        None, description="each patch's most likely words (only with options.top_words > 0)"
    )


FRAME_WARNINGS_DESCRIPTION = (
    "about the frames, e.g. those whose aspect ratio the resize to the model input changes "
    "(naming the frame indices and sizes); empty when there is nothing to say"
)


class RewardsResponse(BaseModel):
    results: list[RewardResultModel]
    model: ModelStamp
    warning: str | None = Field(None, description="set when the weights are synthetic")
    warnings: list[str] = Field(default_factory=list, description=FRAME_WARNINGS_DESCRIPTION)
    timings_ms: dict[str, float]


class TargetsRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    instruction: str = Field(
        ..., min_length=1, max_length=MAX_INSTRUCTION_CHARS, examples=["obtain wool"]
    )


class TargetsResponse(BaseModel):
    target: str | None
    object_centric: bool
    source: ResolutionSource
    resolver: ResolverName = Field(
        ...,
        description="which resolver answered: rules-<domain> (the backend's domain: "
        + ", ".join(f"{kind.domain} for {kind.name}" for kind in BACKENDS)
        + "), llm, or explicit",
    )


class MineclipRewardsTask(BaseModel):
    """The prompts of a video-reward request; the msgpack form validates this part alone (its
    embeddings travel as one float32 block)."""

    model_config = ConfigDict(extra="forbid")

    prompt: str = Field(
        ..., min_length=1, max_length=MAX_INSTRUCTION_CHARS, examples=["hunt a cow"]
    )
    negative_prompts: (
        list[Annotated[str, Field(min_length=1, max_length=MAX_INSTRUCTION_CHARS)]] | None
    ) = Field(
        None,
        min_length=1,
        max_length=MAX_NEGATIVE_PROMPTS,
        description="default: the backend's negative prompts (MineCLIP: COPL's)",
    )


class MineclipRewardsRequest(MineclipRewardsTask):
    """Windows of CLS embeddings (from ``return_embeddings``), oldest first (JSON form)."""

    embeddings: list[
        Annotated[
            list[Annotated[list[float], Field(max_length=MAX_EMBED_DIM)]],
            Field(max_length=MAX_WINDOW_FRAMES),
        ]
    ] = Field(
        ...,
        min_length=1,
        max_length=MAX_VIDEO_WINDOWS,
        description="[B][T][embed_dim]: T up to the backend's video window, embed_dim of /v1/model",
    )


class MineclipRewardsResponse(BaseModel):
    rewards: list[float]
    model: ModelStamp
    warning: str | None = None


class RequestLimitsModel(BaseModel):
    """The per-request bounds this service enforces (a client splits its calls to fit them)."""

    max_body_bytes: int = Field(..., description="largest request body (413 beyond it)")
    max_frames_per_request: int
    max_image_pixels: int = Field(..., description="largest frame, H×W")
    max_request_pixels: int = Field(..., description="all of one request's frames, H×W summed")
    max_new_words_per_request: int = Field(
        ..., description="words one request may add to the text cache"
    )
    max_new_prompts_per_request: int = Field(
        ..., description="video-reward prompts one request may add to the text cache"
    )


class ModelInfoResponse(BaseModel):
    name: str
    backend: str = Field(
        ...,
        examples=["openclip"],
        description="the --backend kind: " + " or ".join(kind.name for kind in BACKENDS),
    )
    architecture: str = Field(
        ..., examples=["ViT-B-16"], description="the model within that kind (mineclip-attn...)"
    )
    fingerprint: str
    weights: WeightsKind
    synthetic: bool
    warning: str | None
    source: str
    grid: list[int] = Field(..., examples=[[10, 16]])
    embed_dim: int
    vocabulary_size: int
    templates: int = Field(..., description="prompt templates in each word's text ensemble")
    device: str
    dtype: str
    ready: bool
    pad_embedding: list[float] | None = Field(
        None, description="CLS of an all-black frame (COPL pads short video windows with it)"
    )
    input_size: list[int] | None = Field(
        None,
        examples=[[160, 256]],
        description="[H, W] the model sees: every frame is resized to it (send frames this "
        "size; larger ones only cost bandwidth)",
    )
    limits: RequestLimitsModel | None = Field(None, description="per-request bounds")


class EmbeddingsTask(BaseModel):
    """An embeddings request besides its frames: nothing (the msgpack form validates that no
    other field came, as the JSON form does)."""

    model_config = ConfigDict(extra="forbid")


class EmbeddingsRequest(EmbeddingsTask):
    """Frames whose CLS image embeddings are wanted (JSON form; the same frame encodings as
    ``RewardsRequest``)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"frames": [{"raw": "<base64 of 160*256*3 bytes>", "shape": [160, 256, 3]}]}
            ]
        },
    )

    frames: list[FrameModel] = Field(
        ..., min_length=1, max_length=MAX_FRAMES_CEILING, description="frames, in order"
    )


class EmbeddingsResponse(BaseModel):
    embeddings: list[list[float]] = Field(
        ..., description="[N][E] CLS image embeddings, in frame order (the video reward's input)"
    )
    model: ModelStamp
    warning: str | None = Field(None, description="set when the weights are synthetic")
    warnings: list[str] = Field(default_factory=list, description=FRAME_WARNINGS_DESCRIPTION)
    timings_ms: dict[str, float]


class VisualizeRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    frame: FrameModel
    instruction: str | None = Field(None, max_length=MAX_INSTRUCTION_CHARS)
    target: str | None = Field(None, max_length=MAX_WORD_CHARS)
    options: RewardOptionsModel = Field(default_factory=RewardOptionsModel)
    scale: Literal["absolute", "auto"] = Field(
        "absolute",
        description="colours: absolute = probability 0–1; auto = this map's own min–max "
        "(the colour bar names the range)",
    )

    @model_validator(mode="after")
    def _one_task(self) -> VisualizeRequest:
        if (self.instruction is None) == (self.target is None):
            raise ValueError("give exactly one of instruction or target")
        return self


class HealthResponse(BaseModel):
    status: str


class ErrorBody(BaseModel):
    code: str
    message: str
    details: dict = Field(default_factory=dict)
    request_id: str | None = None


class ErrorResponse(BaseModel):
    error: ErrorBody
