"""What identifies MineCLIP weights on disk: the official file's md5 and how a file's is taken.

Its own module (standard library only) so that the loader, the downloader and the importer share
the one digest without the models importing the downloader (httpx, tqdm) or the downloader
importing torch.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["OFFICIAL_ATTN_MD5", "file_md5"]

OFFICIAL_ATTN_MD5 = "b5ece9198337cfd117a3bfbd921e56da"
"""md5 of the official MineCLIP ``attn.pth`` (the checkpoint COPL used)."""


def file_md5(path: Path, chunk_bytes: int = 1 << 20) -> str:
    """Return the hex md5 of ``path``, read in chunks so a 1 GB checkpoint never sits in RAM."""
    return md5_of(Path(path), chunk_bytes).hexdigest()


def md5_of(path: Path, chunk_bytes: int = 1 << 20) -> hashlib._Hash:
    """The md5 hasher fed with ``path``'s bytes (callers may keep feeding it)."""
    # usedforsecurity=False: md5 is an integrity check here, and FIPS builds refuse it otherwise.
    hasher = hashlib.md5(usedforsecurity=False)
    with open(path, "rb") as f:
        while chunk := f.read(chunk_bytes):
            hasher.update(chunk)
    return hasher
