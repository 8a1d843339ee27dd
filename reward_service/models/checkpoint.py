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
import os
import pickle
import stat
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ..errors import CheckpointError
from ..options import WeightsKind
from .config import MINECLIP_ATTN, MineCLIPConfig
from .digest import OFFICIAL_ATTN_MD5, file_md5
from .keys import CHECKPOINT_PREFIX, official_names
from .mineclip import MineCLIP
from .synthetic import parse_synthetic, synthetic_model

log = logging.getLogger(__name__)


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
    md5 = check_checkpoint(
        spec, allow_unknown_weights=allow_unknown_weights, expected_md5=expected_md5
    )
    seed = parse_synthetic(spec)  # a valid seed or None: checked above
    if seed is not None:
        log.warning(
            "using SYNTHETIC MineCLIP weights (%s): untrained, rewards are meaningless", spec
        )
        model = synthetic_model(config, seed)
        fingerprint = spec if config == MINECLIP_ATTN else f"{spec}/{config.name}"
        return LoadedModel(model, "synthetic", fingerprint, spec)
    assert md5 is not None  # a file, checked above
    path = Path(checkpoint).expanduser()
    official = md5 == expected_md5
    raw = _read_checkpoint(path, trusted=official)
    state = raw.get("state_dict", raw) if isinstance(raw, dict) else raw
    if not isinstance(state, dict):
        raise CheckpointError(f"{path} holds no state dict (found {type(state).__name__})")
    model = load_state_dict_strict(MineCLIP(config), state)
    kind: WeightsKind = "official" if official else "unverified"
    if not official:
        log.warning("loaded UNVERIFIED weights from %s (md5 %s)", path, md5)
    return LoadedModel(model, kind, f"md5:{md5}", str(path))


def check_checkpoint(
    checkpoint: str | Path,
    *,
    allow_unknown_weights: bool = False,
    expected_md5: str = OFFICIAL_ATTN_MD5,
) -> str | None:
    """Refuse a checkpoint that cannot be loaded, cheaply and before anything slow starts.

    ``serve`` calls it before uvicorn so that a mistyped path or seed is one line on stderr,
    not a lifespan traceback; :func:`load_model` calls it too, so both give the same message.
    The file's md5 is remembered (:func:`checkpoint_md5`), so the load after this check does
    not hash the file a second time.

    Returns:
        The file's md5, or ``None`` for ``synthetic:<seed>``.

    Raises:
        CheckpointError: a bad synthetic seed, a missing path, a directory, an unreadable file,
            or an md5 that is not the official one without ``allow_unknown_weights``; the
            message (one line) names the problem and the fix.

    Example:
        >>> check_checkpoint("synthetic:0") is None
        True
    """
    spec = str(checkpoint)
    try:
        if parse_synthetic(spec) is not None:
            return None
    except ValueError as exc:
        raise CheckpointError(f"{exc}; use e.g. --checkpoint synthetic:0") from exc
    path = Path(checkpoint).expanduser()
    details = {"path": str(path)}
    try:
        mode = path.stat().st_mode
        if stat.S_ISDIR(mode):
            raise CheckpointError(
                f"checkpoint {path} is a directory; pass the file inside it, e.g. "
                f"--checkpoint {path / 'attn.pth'}",
                details=details,
            )
        md5 = checkpoint_md5(path)
    except (FileNotFoundError, NotADirectoryError) as exc:
        raise CheckpointError(
            f"checkpoint file not found: {path}; check the path given as --checkpoint or "
            f"REWARD_SERVICE_CHECKPOINT, or put the weights there with `reward-service weights "
            f"fetch --dest {path}` (or `weights import FILE --dest {path}`)",
            details=details,
        ) from exc
    except OSError as exc:
        raise CheckpointError(
            f"cannot read checkpoint {path}: {exc.strerror or exc}; make it (and its "
            "directories) readable by this user, or point --checkpoint at a readable copy",
            details=details,
        ) from exc
    if md5 != expected_md5 and not allow_unknown_weights:
        raise CheckpointError(
            f"{path} has md5 {md5}, not the official MineCLIP attn checkpoint ({expected_md5}); "
            "download it again (`reward-service weights fetch`), or pass allow_unknown_weights "
            "(--allow-unknown-weights) to load it anyway",
            details={**details, "md5": md5, "expected_md5": expected_md5},
        )
    return md5


# (device, inode, size, mtime, ctime) -> md5: any rewrite of the file changes the key.
_MD5_MEMO: dict[tuple[int, int, int, int, int], str] = {}
_MD5_MEMO_ENTRIES = 8
_SETTLED_NS = 200_000_000  # many kernel ticks


def checkpoint_md5(path: Path) -> str:
    """The md5 of ``path``, hashed once per version of the file in this process.

    Why: start-up checks the checkpoint before uvicorn starts and the loader checks it again;
    hashing the 634 MB file twice would add its whole hashing time to every start. The key is
    the file's identity and its size, mtime and ctime, so a replaced or rewritten file is hashed
    again.
    """
    info = os.stat(path)
    key = (info.st_dev, info.st_ino, info.st_size, info.st_mtime_ns, info.st_ctime_ns)
    md5 = _MD5_MEMO.get(key)
    if md5 is None:
        md5 = file_md5(path)
        # File times are coarse (a kernel tick): a file written just now could be written again
        # with the same stat, so only settled files are remembered (git's "racy" rule).
        if time.time_ns() - max(info.st_mtime_ns, info.st_ctime_ns) > _SETTLED_NS:
            if len(_MD5_MEMO) >= _MD5_MEMO_ENTRIES:
                _MD5_MEMO.clear()
            _MD5_MEMO[key] = md5
    return md5
