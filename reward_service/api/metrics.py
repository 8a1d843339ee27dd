"""Prometheus metrics: request counts and latency by route and status, batch sizes, queue depth,
model time, text-cache hits. One registry per app, so tests can build many apps in one process.
"""

from __future__ import annotations

from collections.abc import Iterator

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, Metric
from prometheus_client.registry import Collector

from ..service import RewardService

LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60)
FRAME_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)


class _TextCacheCollector(Collector):
    """Reads the engine's cache and the batcher's counters at scrape time (no locking on the
    hot path)."""

    def __init__(self, service: RewardService | None) -> None:
        self.service = service

    def collect(self) -> Iterator[Metric]:
        family = CounterMetricFamily(
            "reward_text_cache_lookups",
            "text-feature lookups by where they were served from",
            labels=["cache", "source"],
        )
        if self.service is not None:
            for cache_name, cache in (
                ("words", self.service.engine.word_features),
                ("prompts", self.service.engine.prompt_embeddings),
            ):
                stats = cache.stats
                family.add_metric([cache_name, "memory"], stats.memory_hits)
                family.add_metric([cache_name, "disk"], stats.disk_hits)
                family.add_metric([cache_name, "computed"], stats.computed)
        yield family
        batcher = CounterMetricFamily(
            "reward_batcher_events",
            "micro-batcher outcomes: requests rejected (queue full), expired (deadline passed "
            "in the queue, never computed), failed batches",
            labels=["event"],
        )
        if self.service is not None:
            counts = self.service.batcher.stats
            batcher.add_metric(["rejected"], counts.rejected)
            batcher.add_metric(["expired"], counts.expired)
            batcher.add_metric(["failed_batches"], counts.failed_batches)
        yield batcher


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "reward_http_requests",
            "HTTP requests",
            ["route", "method", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "reward_http_request_seconds",
            "HTTP request latency",
            ["route"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.batch_frames = Histogram(
            "reward_batch_frames",
            "frames per model call",
            buckets=FRAME_BUCKETS,
            registry=self.registry,
        )
        self.model_seconds = Histogram(
            "reward_model_seconds",
            "model time per batch",
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.frames = Counter("reward_frames", "frames scored", registry=self.registry)
        self.queue_frames = Gauge(
            "reward_queue_frames", "frames waiting for the model", registry=self.registry
        )
        self.in_flight = Gauge(
            "reward_in_flight_requests", "requests being served", registry=self.registry
        )
        self._cache_collector = _TextCacheCollector(None)
        self.registry.register(self._cache_collector)

    def attach(self, service: RewardService) -> None:
        """Start observing a service's batches, queue and caches."""
        self._cache_collector.service = service
        self.queue_frames.set_function(lambda: service.batcher.queued_units)
        service.batch_observers.append(self.observe_batch)

    def observe_batch(self, frames: int, seconds: float) -> None:
        self.batch_frames.observe(frames)
        self.model_seconds.observe(seconds)
        self.frames.inc(frames)

    def render(self) -> bytes:
        return generate_latest(self.registry)
