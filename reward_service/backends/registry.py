"""The one table of backend kinds: what ``--backend`` accepts and what each kind brings.

Every place that once asked "is this MineCLIP?" reads a row here instead: the settings (which
``--backend`` values parse, which flags a kind takes), ``serve``'s checkpoint check before
uvicorn starts, the composition root (build the backend, pick the target resolver's domain) and
the wire schemas' descriptions. A new model is one module in this package plus one row of
:data:`BACKENDS`.

The module a row names provides two functions, both taking the
:class:`~reward_service.config.Settings`:

* ``check(settings) -> None``: refuse the checkpoint spec cheaply, before anything slow starts
  (a :class:`~reward_service.errors.CheckpointError` whose one-line message names the fix);
* ``build(settings) -> VisionLanguageBackend``: load the weights and place the backend on its
  device, in its precision (slow: the composition root runs it on the model thread).

This module imports neither torch nor the backends themselves: ``config.py`` reads the table,
and ``reward-service --help`` must not pay for a model stack. A row's module is imported only
when its ``check`` or ``build`` is called.
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..errors import InvalidInputError
from ..options import Domain

if TYPE_CHECKING:
    from ..config import Settings
    from . import VisionLanguageBackend

__all__ = [
    "BACKENDS",
    "BackendKind",
    "backend_kind",
    "backend_pattern",
    "backend_spellings",
    "resolver_domain",
]


@dataclass(frozen=True)
class BackendKind:
    """One kind of backend, as ``--backend`` names it.

    Attributes:
        name: the kind (``mineclip``, ``openclip``): ``--backend name`` or ``name:<arch>``,
            and :attr:`reward_service.backends.BackendInfo.backend`.
        module: the module providing ``check(settings)`` and ``build(settings)``.
        domain: the target resolver's knowledge for this model: ``minecraft`` (Minecraft
            rules and LLM prompt) or ``general`` (domain-independent rules).
        checkpoints: the ``--checkpoint`` specs the kind takes (help text and errors).
        vocabulary: where its default words and prompt templates come from (help text).
        arch: a regular expression of the architecture after ``name:``; ``None`` = the kind
            has one architecture and takes no ``:<arch>``.
        takes_input_size: whether ``--input-size`` applies (otherwise the size is the model's).
        takes_model_preset: whether ``--model-preset`` applies (MineCLIP's tiny test twin).
        needs_checkpoint: whether ``--checkpoint`` must be given (MineCLIP falls back to the
            official weights in the cache).
    """

    name: str
    module: str
    domain: Domain
    checkpoints: str
    vocabulary: str
    arch: str | None = None
    takes_input_size: bool = False
    takes_model_preset: bool = False
    needs_checkpoint: bool = True

    @property
    def pattern(self) -> str:
        """A regular expression of the ``--backend`` values of this kind."""
        return re.escape(self.name) + ("" if self.arch is None else f":{self.arch}")

    @property
    def spelling(self) -> str:
        """How help text writes the kind's ``--backend`` value (``openclip:<arch>``)."""
        return self.name if self.arch is None else f"{self.name}:<arch>"

    def architecture(self, backend: str) -> str:
        """The part of a ``--backend`` value after ``name:`` (empty for a kind without one)."""
        return backend.partition(":")[2]

    def check(self, settings: Settings) -> None:
        """Refuse the configured checkpoint now, in one line (``serve`` calls it before
        uvicorn starts; ``build`` runs it again)."""
        importlib.import_module(self.module).check(settings)

    def build(self, settings: Settings) -> VisionLanguageBackend:
        """The configured backend, loaded and placed (slow)."""
        backend: VisionLanguageBackend = importlib.import_module(self.module).build(settings)
        return backend


_ARCH = r"[A-Za-z0-9][A-Za-z0-9._-]*"

BACKENDS: tuple[BackendKind, ...] = (
    BackendKind(
        name="mineclip",
        module="reward_service.backends.mineclip",
        domain="minecraft",
        checkpoints="a path to attn.pth or synthetic:<seed> (unset: the official weights in "
        "the cache, from reward-service weights fetch)",
        vocabulary="COPL's Minecraft keywords and prompt templates (reward_service/data/)",
        takes_model_preset=True,
        needs_checkpoint=False,
    ),
    BackendKind(
        name="openclip",
        module="reward_service.backends.openclip",
        domain="general",
        checkpoints=(
            "synthetic:<seed>, pretrained:<tag>, demo:vizdoom (a demo model trained here on "
            "ViZDoom labels, not a CLIP) or a local open_clip state-dict file"
        ),
        vocabulary="first-person scenery words (backends/openclip.py) and open_clip's ImageNet "
        "templates",
        arch=_ARCH,
        takes_input_size=True,
    ),
)
"""Every backend kind, the default (MineCLIP) first."""


def backend_pattern() -> str:
    """The regular expression every ``--backend`` value matches (the settings' pattern)."""
    return "^(" + "|".join(kind.pattern for kind in BACKENDS) + ")$"


def backend_spellings() -> str:
    """``mineclip or openclip:<arch>``: the kinds as help text writes them."""
    return " or ".join(kind.spelling for kind in BACKENDS)


def backend_kind(backend: str) -> BackendKind:
    """The row of a ``--backend`` value (``openclip:ViT-B-16`` → the ``openclip`` row).

    Raises:
        InvalidInputError: no row matches; the message lists the kinds.
    """
    for kind in BACKENDS:
        if re.fullmatch(kind.pattern, backend):
            return kind
    raise InvalidInputError(f"unknown backend {backend!r}; expected {backend_spellings()}")


def resolver_domain(name: str) -> Domain:
    """The target resolver's domain of the kind named ``name`` (a backend's
    :attr:`~reward_service.backends.BackendInfo.backend`); a backend outside the table (one
    built in-process) resolves with the default kind's."""
    for kind in BACKENDS:
        if kind.name == name:
            return kind.domain
    return BACKENDS[0].domain
