"""Text features of vocabulary words, computed once: in memory (bounded LRU) and on disk.

A word's feature is COPL's prompt ensemble (every template prompt through the text tower), a
large text batch per word, and a default vocabulary has dozens of words. The disk cache is keyed
by the weights' fingerprint and the template set, so a restart with the same model reads one
small file per word instead of recomputing, and different weights never see each other's
features. Concurrent requests for the same new word wait for one computation instead of each
starting their own.

The disk cache is bounded by total size (``max_disk_bytes``): every request may bring new words,
and a cache that kept all of them would fill the disk. Least recently used files go first; a
file's modification time records its use, so the order survives restarts. The bound is this
process's view: files other replicas write into a shared directory are counted once read.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class CacheStats:
    """Counters for metrics: where each requested word's feature came from."""

    memory_hits: int = 0
    disk_hits: int = 0
    computed: int = 0


class TextFeatureCache:
    """word → float32 [E] feature, computing missing ones with ``encode_word``.

    Args:
        encode_word: computes one word's (normalised) feature, float32 [E].
        namespace: identifies the weights and templates (part of the disk path).
        cache_dir: directory for ``.npy`` files, or ``None`` for memory only.
        max_entries: memory LRU bound.
        max_disk_bytes: disk bound of this namespace's files (``None`` = unbounded).
    """

    def __init__(
        self,
        encode_word: Callable[[str], np.ndarray],
        namespace: str,
        cache_dir: Path | None = None,
        max_entries: int = 4096,
        max_disk_bytes: int | None = None,
    ) -> None:
        if max_entries < 1:
            raise ValueError("max_entries must be >= 1")
        if max_disk_bytes is not None and max_disk_bytes < 1:
            raise ValueError("max_disk_bytes must be >= 1")
        self._encode_word = encode_word
        self._dir = Path(cache_dir) / namespace if cache_dir is not None else None
        self._max_entries = max_entries
        self._memory: OrderedDict[str, np.ndarray] = OrderedDict()
        self._pending: dict[str, Future[np.ndarray]] = {}
        self._lock = threading.Lock()
        self.stats = CacheStats()
        self._max_disk_bytes = max_disk_bytes
        self._disk: OrderedDict[Path, int] = OrderedDict()  # file → bytes, least recent first
        self._disk_bytes = 0
        self._disk_lock = threading.Lock()
        self._scan_disk()

    def __len__(self) -> int:
        return len(self._memory)

    @property
    def disk_bytes(self) -> int:
        """Bytes of this namespace's files that this process knows of."""
        return self._disk_bytes

    def cached(self, word: str) -> bool:
        """Whether ``word``'s feature is in memory or on disk (no computation needed)."""
        with self._lock:
            if word in self._memory:
                return True
        path = self._path(word)
        return path is not None and path.is_file()

    def features(self, words: Sequence[str]) -> np.ndarray:
        """Features of ``words`` in order: float32 [V, E]."""
        return np.stack([self.feature(word) for word in words])

    def feature(self, word: str) -> np.ndarray:
        """One word's feature, from memory, disk, or computed (once, even under concurrency)."""
        with self._lock:
            cached = self._memory.get(word)
            if cached is not None:
                self._memory.move_to_end(word)
                self.stats.memory_hits += 1
                return cached
            pending = self._pending.get(word)
            owner = pending is None
            if owner:
                pending = self._pending[word] = Future()
        assert pending is not None
        if not owner:
            return pending.result()
        try:
            value = self._load(word)
            if value is None:
                value = np.ascontiguousarray(self._encode_word(word), dtype=np.float32)
                self.stats.computed += 1
                self._store(word, value)
            else:
                self.stats.disk_hits += 1
        except BaseException as exc:
            with self._lock:
                del self._pending[word]
            pending.set_exception(exc)
            raise
        with self._lock:
            self._memory[word] = value
            while len(self._memory) > self._max_entries:
                self._memory.popitem(last=False)
            del self._pending[word]
        pending.set_result(value)
        return value

    def _path(self, word: str) -> Path | None:
        if self._dir is None:
            return None
        slug = re.sub(r"[^a-z0-9]+", "-", word.lower()).strip("-")[:40]
        digest = hashlib.sha256(word.encode("utf-8")).hexdigest()[:16]
        return self._dir / f"{slug}-{digest}.npy"

    def _load(self, word: str) -> np.ndarray | None:
        path = self._path(word)
        if path is None or not path.is_file():
            return None
        try:
            value = np.load(path, allow_pickle=False).astype(np.float32, copy=False)
        except (OSError, ValueError, EOFError) as exc:  # corrupt/empty file: recompute it
            log.warning("ignoring unreadable text-cache file %s: %s", path, exc)
            return None
        self._touch(path)
        return value

    def _store(self, word: str, value: np.ndarray) -> None:
        path = self._path(word)
        if path is None:
            return
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.{threading.get_ident()}.tmp")
            with tmp.open("wb") as handle:
                np.save(handle, value, allow_pickle=False)
            os.replace(tmp, path)  # atomic: readers never see a half-written file
            self._touch(path)
        except OSError as exc:  # a read-only cache must not break serving
            log.warning("cannot write text-cache file %s: %s", path, exc)

    # ---------------------------------------------------------------- disk bound

    def _scan_disk(self) -> None:
        """Index the files already there, least recently used first, and trim to the bound."""
        if self._dir is None or not self._dir.is_dir():
            return
        found = []
        for path in self._dir.glob("*.npy"):
            try:
                stat = path.stat()
            except OSError:
                continue
            found.append((stat.st_mtime, path, stat.st_size))
        with self._disk_lock:
            for _, path, size in sorted(found):
                self._disk[path] = size
                self._disk_bytes += size
            self._evict()

    def _touch(self, path: Path) -> None:
        """Record a use of ``path`` (now the most recent) and evict past the bound."""
        try:
            now_ns = time.time_ns()  # explicit: the file system's own clock is coarse (a tick)
            os.utime(path, ns=(now_ns, now_ns))
            size = path.stat().st_size
        except OSError:
            return
        with self._disk_lock:
            self._disk_bytes += size - self._disk.pop(path, 0)
            self._disk[path] = size
            self._evict()

    def _evict(self) -> None:
        """Delete least recently used files until the bound holds (the newest file stays)."""
        if self._max_disk_bytes is None:
            return
        while self._disk_bytes > self._max_disk_bytes and len(self._disk) > 1:
            path, size = self._disk.popitem(last=False)
            self._disk_bytes -= size
            try:
                path.unlink(missing_ok=True)
            except OSError as exc:
                log.warning("cannot evict text-cache file %s: %s", path, exc)
