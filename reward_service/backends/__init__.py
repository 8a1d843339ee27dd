"""The narrow interface the engine is written against: a vision-language backend.

A backend turns frames into per-patch features and texts into embeddings of one joint space;
everything else (vocabularies, prompt ensembles, caches, scoring, batching, HTTP) is generic and
lives outside it. MineCLIP (:mod:`.mineclip`) is the first implementation; a new model is a new
module here implementing :class:`VisionLanguageBackend` plus one row of :data:`.registry.BACKENDS`
(and nothing outside that module, its row and its vocabulary files knows which model it is).

Conventions shared by every member:

* Tensors cross the boundary **on CPU**: frames go in as CPU uint8, features come back as CPU
  float32. Moving to and from the accelerator (pinned copies included) is the backend's job.
* E is :attr:`~VisionLanguageBackend.embed_dim`; the grid is (rows, cols) =
  :attr:`~VisionLanguageBackend.grid`; every confidence map has that shape.
* The backend never caches texts (:mod:`reward_service.text.features` does) and never chunks a
  batch: it states the most frames one call may get
  (:attr:`~VisionLanguageBackend.max_batch_frames`, as TEI's backends state ``max_batch_size``),
  and the engine and the service's batcher keep to it.

Example, a backend written in a few lines (what the protocol's tests do):

    >>> import torch
    >>> class Constant:
    ...     grid, embed_dim, input_size, logit_scale = (2, 3), 4, (32, 48), 100.0
    ...     max_batch_frames = 8
    ...     prompt_templates, default_vocabulary = ("a {}",), ("sky", "cow")
    ...     info = BackendInfo("constant", "test:0", "synthetic", "test", "cpu", "float32")
    ...     def encode_frames(self, frames):
    ...         n = frames.shape[0]
    ...         patches = torch.nn.functional.normalize(torch.ones(n, 2, 3, 4), dim=-1)
    ...         return FrameFeatures(patches, torch.ones(n, 4))
    ...     def encode_texts(self, texts):
    ...         return torch.ones(len(texts), 4)
    >>> isinstance(Constant(), VisionLanguageBackend)
    True
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from ..options import WeightsKind

if TYPE_CHECKING:  # torch loads with a backend, not with the registry (config.py reads it)
    import torch

__all__ = [
    "BackendInfo",
    "FrameFeatures",
    "ModelInfo",
    "VideoRewardBackend",
    "VisionLanguageBackend",
]


@dataclass(frozen=True)
class FrameFeatures:
    """Output of the image side for N frames (float32, on CPU).

    Attributes:
        patch_features: [N, rows, cols, E] L2-normalised per-patch features.
        cls_embeddings: [N, E] image embeddings of the whole frame (not normalised), e.g. for
            the MineCLIP video reward.
    """

    patch_features: torch.Tensor
    cls_embeddings: torch.Tensor

    def __len__(self) -> int:
        return self.patch_features.shape[0]

    def select(self, index: slice | Sequence[int]) -> FrameFeatures:
        """The features of a subset of frames (a request's slice of a shared batch)."""
        if isinstance(index, slice):
            return FrameFeatures(self.patch_features[index], self.cls_embeddings[index])
        import torch

        rows = torch.as_tensor(list(index), dtype=torch.long)
        return FrameFeatures(self.patch_features[rows], self.cls_embeddings[rows])


@dataclass(frozen=True)
class BackendInfo:
    """What a backend runs, and whether its outputs mean anything.

    Attributes:
        name: the architecture (e.g. ``mineclip-attn``); part of every cache key.
        fingerprint: a stable id of the weights (``md5:<hex>``, ``synthetic:<seed>``, a hub
            revision...); text features cached on disk are keyed by it.
        weights: ``official`` / ``unverified`` / ``synthetic`` (see
            :data:`reward_service.options.WeightsKind`).
        source: where the weights came from (a path, a spec, a hub name).
        device: where the model runs (``cpu``, ``cuda:0``).
        dtype: the precision the image side runs in (``float32``, ``bfloat16``, ``float16``);
            texts may run in another one (MineCLIP keeps its text tower in float32).
        backend: the backend's kind as ``--backend`` spells it (``mineclip``, ``openclip``), so
            a client need not parse :attr:`name`.
        architecture: the model architecture within that kind (``mineclip-attn``,
            ``ViT-B-16``); empty = the same as :attr:`name`.
    """

    name: str
    fingerprint: str
    weights: WeightsKind
    source: str
    device: str
    dtype: str
    backend: str = "custom"
    architecture: str = ""

    @property
    def synthetic(self) -> bool:
        """Untrained weights: every reward computed from them is meaningless."""
        return self.weights == "synthetic"


@dataclass(frozen=True)
class ModelInfo:
    """What an engine has loaded (its backend's :class:`BackendInfo`, grid and sizes, and the
    text side's vocabulary and templates), and whether its rewards mean anything
    (``synthetic`` = untrained): what ``GET /v1/model`` and every response's stamp say."""

    name: str
    fingerprint: str
    weights: WeightsKind
    synthetic: bool
    source: str
    grid: tuple[int, int]
    embed_dim: int
    vocabulary_size: int
    templates: int
    device: str
    dtype: str
    input_size: tuple[int, int]  # (H, W) every frame is resized to
    backend: str = "custom"  # the backend's kind: mineclip, openclip
    architecture: str = ""  # within that kind: mineclip-attn, ViT-B-16

    @classmethod
    def of(cls, backend: VisionLanguageBackend, *, vocabulary_size: int) -> ModelInfo:
        """``backend`` described, its default vocabulary (as the engine holds it) of
        ``vocabulary_size`` words."""
        info = backend.info
        return cls(
            name=info.name,
            fingerprint=info.fingerprint,
            weights=info.weights,
            synthetic=info.synthetic,
            source=info.source,
            grid=backend.grid,
            embed_dim=backend.embed_dim,
            vocabulary_size=vocabulary_size,
            templates=len(backend.prompt_templates),
            device=info.device,
            dtype=info.dtype,
            input_size=backend.input_size,
            backend=info.backend,
            architecture=info.architecture or info.name,
        )


@runtime_checkable
class VisionLanguageBackend(Protocol):
    """A vision-language model seen as the focal reward needs it.

    Attributes:
        info: name, weights and placement (:class:`BackendInfo`).
        grid: (rows, cols) of the patch grid of one frame: the shape of every confidence map.
        embed_dim: E, the width of the joint image/text space.
        input_size: (height, width) of the uint8 frames :meth:`encode_frames` takes; the engine
            resizes other frames to it (:mod:`reward_service.frames`).
        logit_scale: the softmax temperature applied to patch-word cosines (CLIP's
            ``exp(logit_scale)``, ≈100), a plain float.
        prompt_templates: the prompt-ensemble templates, each with one ``{}`` for the word; a
            word's feature is the renormalised mean of its templates' normalised embeddings.
        default_vocabulary: the words a target competes against unless a request gives its own.
        max_batch_frames: the most frames one :meth:`encode_frames` call may get (it bounds the
            call's peak memory): the engine chunks longer inputs, and the service's batcher never
            gathers more (a larger ``batching.max_batch_frames`` is reported at startup).
    """

    info: BackendInfo
    grid: tuple[int, int]
    embed_dim: int
    input_size: tuple[int, int]
    logit_scale: float
    prompt_templates: tuple[str, ...]
    default_vocabulary: tuple[str, ...]
    max_batch_frames: int

    def encode_frames(self, frames: torch.Tensor) -> FrameFeatures:
        """uint8 RGB [n, H, W, 3] on CPU, n ≤ :attr:`max_batch_frames`, already of
        :attr:`input_size` (channels last, as decoded) → :class:`FrameFeatures` (float32, CPU;
        patch features L2-normalised).

        The backend does its own normalisation (mean/std), device transfer and precision. A
        frame's features must not depend on the other frames of the call beyond the
        precision's rounding (float32: bit-identical; see the README's batch-invariance note).
        """
        ...

    def encode_texts(self, texts: Sequence[str]) -> torch.Tensor:
        """Prompts → float32 [len(texts), E] on CPU, **not** normalised (the text tower's raw
        output; tokenisation and truncation to the model's context are the backend's)."""
        ...


@runtime_checkable
class VideoRewardBackend(VisionLanguageBackend, Protocol):
    """A backend that also scores windows of frames against prompts (MineCLIP's video reward).

    Attributes:
        max_video_frames: the longest window :meth:`video_logits` accepts.
        negative_prompts: the default prompts a task prompt competes with.
    """

    max_video_frames: int
    negative_prompts: tuple[str, ...]

    def video_logits(self, windows: torch.Tensor, texts: torch.Tensor) -> torch.Tensor:
        """CLS embeddings float32 [B, T, E] (T ≤ :attr:`max_video_frames`) and raw prompt
        embeddings [P, E] (from :meth:`encode_texts`), both on CPU → scaled logits [B, P],
        float32 on CPU."""
        ...
