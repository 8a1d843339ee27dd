"""Loading MineCLIP weights: official checkpoints, bare state dicts, or ``synthetic:<seed>``.

Why strict: COPL's loader (``state_dict.update(sd)``) silently keeps random init for any name it
does not find, which produces a service that answers confidently with an untrained model. Here
every official name must be present with its shape, nothing unexpected may be left over, and the
first offending key is named in the error.

Why the md5: the official ``attn.pth`` has one known digest. Anything else is refused unless the
caller explicitly allows unknown weights, so nobody serves a wrong file believing it is the paper's.
"""

from __future__ import annotations

import logging
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch

from ..errors import CheckpointError
from ..weights_fetch import OFFICIAL_ATTN_MD5, file_md5
from .config import MINECLIP_ATTN, MineCLIPConfig
from .keys import CHECKPOINT_PREFIX, official_names
from .mineclip import MineCLIP
from .synthetic import parse_synthetic, synthetic_model

log = logging.getLogger(__name__)

WeightsKind = Literal["official", "unverified", "synthetic"]


@dataclass(frozen=True)
class LoadedModel:
    """A model and what is known about its weights.

    Attributes:
        model: the network, in eval mode, on CPU in float32.
        kind: ``official`` (md5 of the paper's file), ``unverified`` (user allowed an unknown
            file) or ``synthetic`` (generated, untrained: its rewards are meaningless).
        fingerprint: a stable id of the weights (``md5:<hex>`` or ``synthetic:<seed>``); caches
            of derived data (text embeddings) are keyed by it.
        source: where the weights came from (a path or the synthetic spec).
    """

    model: MineCLIP
    kind: WeightsKind
    fingerprint: str
    source: str

    @property
    def synthetic(self) -> bool:
        return self.kind == "synthetic"


def official_state_dict(model: MineCLIP) -> dict[str, torch.Tensor]:
    """Our parameters spelled as an official checkpoint's ``state_dict`` (all aliases, prefixed)."""
    state: dict[str, torch.Tensor] = {}
    for name, param in model.named_parameters():
        for alias in official_names(name).aliases:
            state[CHECKPOINT_PREFIX + alias] = param.detach()
    return state


def save_official_checkpoint(model: MineCLIP, path: Path) -> None:
    """Write ``{"state_dict": ...}`` in the official layout (used for tests and conversions)."""
    torch.save({"state_dict": official_state_dict(model)}, path)


def _strip_prefix(state: dict[str, Any]) -> dict[str, Any]:
    """Accept keys with or without the ``model.`` prefix (not a mix)."""
    bad = next((key for key in state if not isinstance(key, str)), None)
    if bad is not None:
        raise CheckpointError(f"checkpoint key {bad!r} is not a string", details={"key": repr(bad)})
    prefixed = [key.startswith(CHECKPOINT_PREFIX) for key in state]
    if all(prefixed):
        return {key[len(CHECKPOINT_PREFIX) :]: value for key, value in state.items()}
    if any(prefixed):
        first = next(key for key in state if key.startswith(CHECKPOINT_PREFIX))
        raise CheckpointError(
            f"checkpoint mixes prefixed and unprefixed keys (e.g. {first!r})",
            details={"key": first},
        )
    return state


def load_state_dict_strict(model: MineCLIP, raw: dict[str, Any]) -> MineCLIP:
    """Copy an official-layout state dict into ``model``, checking every key and shape.

    Raises:
        CheckpointError: naming the first missing, unexpected or mis-shaped key.
    """
    state = _strip_prefix(raw)
    expected: dict[str, tuple[str, tuple[int, ...]]] = {}
    for name, param in model.named_parameters():
        for alias in official_names(name).aliases:
            expected[alias] = (name, tuple(param.shape))
    for key, (_, shape) in expected.items():
        if key not in state:
            raise CheckpointError(f"checkpoint is missing key {key!r}", details={"key": key})
        value = state[key]
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f"checkpoint key {key!r} is not a tensor", details={"key": key})
        if tuple(value.shape) != shape:
            raise CheckpointError(
                f"checkpoint key {key!r} has shape {list(value.shape)}, expected {list(shape)}",
                details={"key": key, "shape": list(value.shape), "expected": list(shape)},
            )
    unexpected = [key for key in state if key not in expected]
    if unexpected:
        raise CheckpointError(
            f"checkpoint has unexpected key {unexpected[0]!r} ({len(unexpected)} in all)",
            details={"key": unexpected[0], "count": len(unexpected)},
        )
    params = dict(model.named_parameters())
    with torch.no_grad():
        for name, param in params.items():
            param.copy_(state[official_names(name).canonical].to(torch.float32))
    return model.eval()


def _read_checkpoint(path: Path, trusted: bool) -> dict[str, Any]:
    """torch.load with ``weights_only`` unless the file is the known official one."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if not trusted:
            raise CheckpointError(
                f"{path} contains pickled objects other than tensors and is not the official "
                "checkpoint; refusing to unpickle it",
                details={"path": str(path)},
            ) from exc
    except Exception as exc:  # corrupt files raise anything: UnicodeDecodeError, struct.error...
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc


def load_model(
    checkpoint: str | Path,
    *,
    config: MineCLIPConfig = MINECLIP_ATTN,
    allow_unknown_weights: bool = False,
    expected_md5: str = OFFICIAL_ATTN_MD5,
) -> LoadedModel:
    """Load MineCLIP from a checkpoint path or ``"synthetic:<seed>"``.

    Args:
        checkpoint: path to ``attn.pth`` (official ``{"state_dict": ...}`` or a bare state dict,
            keys with or without ``model.``), or ``synthetic:<seed>``.
        config: the architecture; the official checkpoint is ``MINECLIP_ATTN``.
        allow_unknown_weights: accept a file whose md5 is not the official one.
        expected_md5: the digest that identifies the official weights.

    Example:
        >>> from reward_service.models.config import TINY
        >>> loaded = load_model("synthetic:0", config=TINY)
        >>> loaded.kind, loaded.fingerprint
        ('synthetic', 'synthetic:0')
    """
    spec = str(checkpoint)
    try:
        seed = parse_synthetic(spec)
    except ValueError as exc:
        raise CheckpointError(str(exc)) from exc
    if seed is not None:
        log.warning(
            "using SYNTHETIC MineCLIP weights (%s): untrained, rewards are meaningless", spec
        )
        model = synthetic_model(config, seed)
        fingerprint = spec if config == MINECLIP_ATTN else f"{spec}/{config.name}"
        return LoadedModel(model, "synthetic", fingerprint, spec)
    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise CheckpointError(f"checkpoint file not found: {path}", details={"path": str(path)})
    md5 = file_md5(path)
    official = md5 == expected_md5
    if not official and not allow_unknown_weights:
        raise CheckpointError(
            f"{path} has md5 {md5}, not the official MineCLIP attn checkpoint ({expected_md5}); "
            "pass allow_unknown_weights (--allow-unknown-weights) to load it anyway",
            details={"path": str(path), "md5": md5, "expected_md5": expected_md5},
        )
    raw = _read_checkpoint(path, trusted=official)
    state = raw.get("state_dict", raw) if isinstance(raw, dict) else raw
    if not isinstance(state, dict):
        raise CheckpointError(f"{path} holds no state dict (found {type(state).__name__})")
    model = load_state_dict_strict(MineCLIP(config), state)
    kind: WeightsKind = "official" if official else "unverified"
    if not official:
        log.warning("loaded UNVERIFIED weights from %s (md5 %s)", path, md5)
    return LoadedModel(model, kind, f"md5:{md5}", str(path))
