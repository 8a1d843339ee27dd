"""Copy a checkpoint downloaded by hand into the weights destination, verified and atomically.

Why it exists: Google Drive refuses scripted downloads of the official ``attn.pth`` when its quota
is spent, and a cluster must not send every pod to Drive. A file fetched once in a browser (or
from an artifact store) is imported with ``reward-service weights import PATH``: the md5 is checked
the same way the loader checks it, and the destination only ever holds a complete, verified copy
(a temporary file in the same directory, fsynced, then renamed), so a pod reading the volume
never sees half a file.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import tempfile
from pathlib import Path
from typing import BinaryIO

from ..errors import CheckpointError
from .fetch import OFFICIAL_ATTN_MD5, file_md5, fsync_dir, progress_bar

logger = logging.getLogger(__name__)

_COPY_CHUNK_BYTES = 1 << 20


def import_weights(
    source: Path,
    dest: Path,
    *,
    expected_md5: str = OFFICIAL_ATTN_MD5,
    allow_unknown_weights: bool = False,
    progress: bool = True,
) -> Path:
    """Copy ``source`` to ``dest`` if its md5 is the official one (or unknown ones are allowed).

    Idempotent: when ``dest`` already holds the same bytes, nothing is written. The source is
    read once while copying and hashed on the way; the copy is renamed into place only if that
    hash is acceptable, so a refused file never reaches ``dest``.

    Args:
        source: the file to import (e.g. ``~/Downloads/attn.pth``).
        dest: where the service looks for the checkpoint (``<cache_dir>/weights/attn.pth``).
        expected_md5: the digest of the official weights.
        allow_unknown_weights: import a file of another md5 (``serve`` then needs
            ``--allow-unknown-weights`` too, and reports the weights as unverified).
        progress: show a progress bar on stderr.

    Returns:
        ``dest``.

    Raises:
        CheckpointError: the source is missing, a directory or unreadable, its md5 is unknown
            and not allowed, or the destination cannot be written. The message names the fix.

    Example:
        >>> import_weights(Path("~/Downloads/attn.pth").expanduser(),
        ...                Path("/weights/attn.pth"))  # doctest: +SKIP
        PosixPath('/weights/attn.pth')
    """
    source, dest = Path(source).expanduser(), Path(dest).expanduser()
    expected = expected_md5.lower()
    _check_source(source)
    try:
        if dest.is_file() and dest.stat().st_size == source.stat().st_size:
            source_md5 = file_md5(source)
            if dest.samefile(source) or file_md5(dest) == source_md5:
                _check_md5(source_md5, expected, source, allow_unknown_weights)
                logger.info("%s already holds the bytes of %s; nothing to do", dest, source)
                return dest
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
        tmp = Path(tmp_name)
        try:
            with os.fdopen(fd, "wb") as out:
                actual = _copy_hashing(source, out, progress, dest.name)
                out.flush()
                os.fsync(out.fileno())
            _check_md5(actual, expected, source, allow_unknown_weights)
            os.replace(tmp, dest)
        finally:
            tmp.unlink(missing_ok=True)
        fsync_dir(dest.parent)
    except OSError as exc:
        raise CheckpointError(
            f"cannot import {source} into {dest}: {exc}; check that the destination directory "
            "is writable and has room for the file (--dest picks another place)",
            details={"path": str(source), "dest": str(dest)},
        ) from exc
    logger.info("imported %s to %s (md5 %s)", source, dest, actual)
    return dest


def _check_source(source: Path) -> None:
    if source.is_dir():
        raise CheckpointError(
            f"{source} is a directory; pass the checkpoint file itself (e.g. {source}/attn.pth)",
            details={"path": str(source)},
        )
    if not source.is_file():
        raise CheckpointError(
            f"{source} does not exist; pass the path of the downloaded attn.pth",
            details={"path": str(source)},
        )
    with contextlib.suppress(OSError), open(source, "rb"):
        return
    raise CheckpointError(
        f"{source} is not readable; fix its permissions (chmod a+r) and run again",
        details={"path": str(source)},
    )


def _check_md5(actual: str, expected: str, source: Path, allow_unknown_weights: bool) -> None:
    if actual == expected:
        return
    if not allow_unknown_weights:
        raise CheckpointError(
            f"{source} has md5 {actual}, not the official MineCLIP attn checkpoint ({expected}): "
            "a truncated or different file (an HTML page saved by the browser?); download it "
            "again, or pass --allow-unknown-weights to import it anyway",
            details={"path": str(source), "md5": actual, "expected_md5": expected},
        )
    logger.warning(
        "importing %s of unknown md5 %s (serve needs --allow-unknown-weights)", source, actual
    )


def _copy_hashing(source: Path, out: BinaryIO, progress: bool, name: str) -> str:
    hasher = hashlib.md5(usedforsecurity=False)
    total = source.stat().st_size
    with open(source, "rb") as f, progress_bar(total, name, enabled=progress) as bar:
        while chunk := f.read(_COPY_CHUNK_BYTES):
            out.write(chunk)
            hasher.update(chunk)
            bar.update(len(chunk))
    return hasher.hexdigest()
