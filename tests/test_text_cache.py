"""TextFeatureCache: memory LRU, disk persistence, corrupt/unwritable files, single flight."""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from reward_service.text.cache import TextFeatureCache

DIM = 8
NAMESPACE = "weights-a/words"


def word_vector(word: str) -> np.ndarray:
    """A deterministic unit vector per word (float64, so the cache's float32 cast is visible)."""
    raw = np.frombuffer(hashlib.sha256(word.encode()).digest()[:DIM], dtype=np.uint8)
    vector = raw.astype(np.float64) + 1.0
    return vector / np.linalg.norm(vector)


class CountingEncoder:
    """``encode_word`` that records every call, optionally slow or failing the first N calls."""

    def __init__(self, delay_s: float = 0.0, fail_first: int = 0) -> None:
        self.calls: list[str] = []
        self.delay_s = delay_s
        self.fail_first = fail_first
        self._lock = threading.Lock()

    def __call__(self, word: str) -> np.ndarray:
        with self._lock:
            self.calls.append(word)
            fail = len(self.calls) <= self.fail_first
        if self.delay_s:
            time.sleep(self.delay_s)
        if fail:
            raise RuntimeError(f"encoder failed on {word!r}")
        return word_vector(word)


@pytest.fixture
def encoder() -> CountingEncoder:
    return CountingEncoder()


def npy_files(root: Path) -> list[Path]:
    return sorted(root.rglob("*.npy"))


def test_text_cache_memory_hit(encoder):
    cache = TextFeatureCache(encoder, NAMESPACE)
    first = cache.feature("cow")
    second = cache.feature("cow")
    assert encoder.calls == ["cow"]
    assert first.dtype == np.float32
    assert first.shape == (DIM,)
    np.testing.assert_allclose(first, word_vector("cow"), rtol=1e-6)
    np.testing.assert_array_equal(first, second)
    assert (cache.stats.memory_hits, cache.stats.disk_hits, cache.stats.computed) == (1, 0, 1)
    assert len(cache) == 1


def test_text_cache_features_stacks_in_order(encoder):
    cache = TextFeatureCache(encoder, NAMESPACE)
    stacked = cache.features(["pig", "cow", "pig"])
    assert stacked.shape == (3, DIM)
    assert stacked.dtype == np.float32
    np.testing.assert_allclose(stacked[0], word_vector("pig"), rtol=1e-6)
    np.testing.assert_allclose(stacked[1], word_vector("cow"), rtol=1e-6)
    assert encoder.calls == ["pig", "cow"]


def test_text_cache_lru_evicts_least_recently_used(encoder):
    cache = TextFeatureCache(encoder, NAMESPACE, max_entries=2)
    cache.feature("a")
    cache.feature("b")
    cache.feature("a")  # a is now the most recent
    cache.feature("c")  # evicts b
    assert len(cache) == 2
    assert encoder.calls == ["a", "b", "c"]
    cache.feature("a")
    cache.feature("c")
    assert encoder.calls == ["a", "b", "c"]
    cache.feature("b")  # memory only: evicted means recomputed
    assert encoder.calls == ["a", "b", "c", "b"]
    assert len(cache) == 2


def test_text_cache_max_entries_must_be_positive(encoder):
    with pytest.raises(ValueError, match="max_entries"):
        TextFeatureCache(encoder, NAMESPACE, max_entries=0)


def test_text_cache_memory_only_writes_nothing(encoder, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    TextFeatureCache(encoder, NAMESPACE, cache_dir=None).feature("cow")
    assert list(tmp_path.iterdir()) == []


def test_text_cache_disk_persistence(encoder, tmp_path):
    first = TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path)
    written = first.features(["cow", "zombie pigman"])
    assert len(npy_files(tmp_path / NAMESPACE)) == 2

    second_encoder = CountingEncoder()
    second = TextFeatureCache(second_encoder, NAMESPACE, cache_dir=tmp_path)
    read = second.features(["cow", "zombie pigman"])
    assert second_encoder.calls == []
    assert (second.stats.computed, second.stats.disk_hits) == (0, 2)
    np.testing.assert_array_equal(read, written)
    second.feature("cow")
    assert second.stats.memory_hits == 1  # loaded once from disk, then from memory


def test_text_cache_evicted_word_comes_back_from_disk(encoder, tmp_path):
    cache = TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path, max_entries=1)
    cache.feature("a")
    cache.feature("b")  # evicts a from memory, not from disk
    cache.feature("a")
    assert encoder.calls == ["a", "b"]
    assert cache.stats.disk_hits == 1


def test_text_cache_different_namespace_recomputes(encoder, tmp_path):
    TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path).feature("cow")
    other_encoder = CountingEncoder()
    other = TextFeatureCache(other_encoder, "weights-b/words", cache_dir=tmp_path)
    other.feature("cow")
    assert other_encoder.calls == ["cow"]
    assert other.stats.computed == 1
    assert len(npy_files(tmp_path)) == 2


@pytest.mark.parametrize(
    "corrupt", [b"", b"not a numpy file at all", b"\x93NUMPY\x01\x00garbage"], ids=repr
)
def test_text_cache_corrupt_file_is_ignored_and_recomputed(encoder, tmp_path, caplog, corrupt):
    TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path).feature("cow")
    (path,) = npy_files(tmp_path)
    path.write_bytes(corrupt)

    second_encoder = CountingEncoder()
    second = TextFeatureCache(second_encoder, NAMESPACE, cache_dir=tmp_path)
    with caplog.at_level(logging.WARNING, logger="reward_service.text.cache"):
        value = second.feature("cow")
    assert second_encoder.calls == ["cow"]
    np.testing.assert_allclose(value, word_vector("cow"), rtol=1e-6)
    assert any(
        record.levelno == logging.WARNING and str(path) in record.getMessage()
        for record in caplog.records
    ), caplog.text

    third_encoder = CountingEncoder()  # the recomputed value overwrote the corrupt file
    TextFeatureCache(third_encoder, NAMESPACE, cache_dir=tmp_path).feature("cow")
    assert third_encoder.calls == []


def test_text_cache_unwritable_dir_still_serves(encoder, tmp_path, caplog):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a regular file where the cache directory's parent should be")
    cache = TextFeatureCache(encoder, NAMESPACE, cache_dir=blocker / "cache")
    with caplog.at_level(logging.WARNING, logger="reward_service.text.cache"):
        value = cache.feature("cow")
    np.testing.assert_allclose(value, word_vector("cow"), rtol=1e-6)
    assert "cannot write text-cache file" in caplog.text
    assert cache.feature("cow") is value
    assert encoder.calls == ["cow"]
    assert blocker.is_file()


def _hammer(cache: TextFeatureCache, word: str, threads: int) -> list[np.ndarray | BaseException]:
    """Ask for ``word`` from ``threads`` threads released together; results or exceptions."""
    barrier = threading.Barrier(threads)

    def ask() -> np.ndarray | BaseException:
        barrier.wait()
        try:
            return cache.feature(word)
        except Exception as exc:
            return exc

    with ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(lambda _: ask(), range(threads)))


def test_text_cache_concurrent_new_word_computed_once(tmp_path):
    encoder = CountingEncoder(delay_s=0.2)
    cache = TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path)
    results = _hammer(cache, "cow", threads=8)
    assert encoder.calls == ["cow"]
    assert cache.stats.computed == 1
    for result in results:
        assert isinstance(result, np.ndarray)
        np.testing.assert_array_equal(result, results[0])
    assert len(npy_files(tmp_path)) == 1


def test_text_cache_encode_error_reaches_all_waiters_then_retries():
    encoder = CountingEncoder(delay_s=0.2, fail_first=1)
    cache = TextFeatureCache(encoder, NAMESPACE)
    results = _hammer(cache, "cow", threads=8)
    assert encoder.calls == ["cow"]
    assert all(isinstance(result, RuntimeError) for result in results), results
    assert all("encoder failed" in str(result) for result in results)
    assert len(cache) == 0
    assert cache.stats.computed == 0

    value = cache.feature("cow")  # nothing poisoned: the next call computes again
    assert encoder.calls == ["cow", "cow"]
    np.testing.assert_allclose(value, word_vector("cow"), rtol=1e-6)
    assert cache.stats.computed == 1


def test_text_cache_disk_bound_evicts_least_recently_used(tmp_path: Path) -> None:
    encoder = CountingEncoder()
    probe = TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path)
    probe.feature("probe")
    file_bytes = probe.disk_bytes
    assert file_bytes > 0
    for path in (tmp_path / NAMESPACE).glob("*.npy"):
        path.unlink()

    cache = TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path, max_disk_bytes=3 * file_bytes)
    for word in ("cow", "pig", "sheep"):
        cache.feature(word)
    reader = TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path, max_disk_bytes=3 * file_bytes)
    reader.feature("cow")  # a disk hit: cow becomes the most recently used file
    reader.feature("wolf")  # a fourth file: the least recently used one (pig) goes
    files = sorted((tmp_path / NAMESPACE).glob("*.npy"))
    assert len(files) == 3 and reader.disk_bytes == 3 * file_bytes
    assert not reader.cached("pig") and reader.cached("cow") and reader.cached("sheep")
    # a restart reads the order back from the files' times and keeps the bound
    restarted = TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path, max_disk_bytes=file_bytes)
    assert restarted.disk_bytes == file_bytes
    assert restarted.cached("wolf") and not restarted.cached("cow")


def test_text_cache_disk_bound_below_one_file_keeps_the_newest(tmp_path: Path) -> None:
    """A bound smaller than one file still keeps the newest file (the docstring's promise):
    evicting it too would leave every word to be recomputed after each restart."""
    encoder = CountingEncoder()
    cache = TextFeatureCache(encoder, NAMESPACE, cache_dir=tmp_path, max_disk_bytes=1)
    cache.feature("cow")
    cache.feature("pig")
    files = npy_files(tmp_path)
    assert len(files) == 1 and cache.disk_bytes == files[0].stat().st_size > 1
    restarted = TextFeatureCache(CountingEncoder(), NAMESPACE, cache_dir=tmp_path)
    assert restarted.cached("pig") and not restarted.cached("cow")  # nothing in its memory
    np.testing.assert_array_equal(restarted.feature("pig"), word_vector("pig").astype(np.float32))
    assert restarted.stats.computed == 0  # read back from the one file left
