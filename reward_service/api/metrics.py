"""Prometheus metrics: request counts and latency by route and status, batch sizes, queue depth,
model time, text-cache hits. One registry per app, so tests can build many apps in one process.
"""

from __future__ import annotations

from collections.abc import Iterator

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, Metric
from prometheus_client.registry import Collector

from ..serving.service import RewardService

HANDLE_METHOD = "handle"
"""The ``method`` label of calls through a Ray Serve handle (``reward_service.ray``): counted with
the HTTP requests of the same route, apart from them by this label (no HTTP method is written in
lower case, and odd ones count as ``other``)."""

LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60)
FRAME_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256)


class _ServiceCollector(Collector):
    """Reads the service's text-cache and batcher counters at scrape time (no locking on the
    hot path)."""

    def __init__(self, service: RewardService | None) -> None:
        self.service = service

    def collect(self) -> Iterator[Metric]:
        stats = self.service.stats() if self.service is not None else None
        family = CounterMetricFamily(
            "reward_text_cache_lookups",
            "text-feature lookups by where they were served from",
            labels=["cache", "source"],
        )
        if stats is not None:
            for cache_name, cache in stats.text_caches.items():
                family.add_metric([cache_name, "memory"], cache.memory_hits)
                family.add_metric([cache_name, "disk"], cache.disk_hits)
                family.add_metric([cache_name, "computed"], cache.computed)
        yield family
        batcher = CounterMetricFamily(
            "reward_batcher_events",
            "micro-batcher outcomes: requests rejected (queue full), expired (deadline passed "
            "in the queue, never computed), failed batches",
            labels=["event"],
        )
        if stats is not None:
            batcher.add_metric(["rejected"], stats.batcher.rejected)
            batcher.add_metric(["expired"], stats.batcher.expired)
            batcher.add_metric(["failed_batches"], stats.batcher.failed_batches)
        yield batcher


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "reward_http_requests",
            'HTTP requests, and Ray Serve handle calls (method="handle") by their route',
            ["route", "method", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "reward_http_request_seconds",
            'HTTP request latency, and Ray Serve handle calls\' (method="handle")',
            ["route", "method"],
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
        self._service_collector = _ServiceCollector(None)
        self.registry.register(self._service_collector)

    def attach(self, service: RewardService) -> None:
        """Start reading a service's queue and counters (its batches arrive through
        :meth:`observe_batch`, the service's ``on_batch`` observer)."""
        self._service_collector.service = service
        self.queue_frames.set_function(lambda: service.stats().queued_frames)

    def observe_request(self, route: str, method: str, status: int, seconds: float) -> None:
        """One answered request: an HTTP one (the request observer) or a handle call."""
        self.requests.labels(route, method, str(status)).inc()
        self.latency.labels(route, method).observe(seconds)

    def observe_batch(self, frames: int, seconds: float) -> None:
        """The service's :data:`~reward_service.serving.service.BatchObserver`: one model batch."""
        self.batch_frames.observe(frames)
        self.model_seconds.observe(seconds)
        self.frames.inc(frames)

    def render(self) -> bytes:
        return generate_latest(self.registry)
