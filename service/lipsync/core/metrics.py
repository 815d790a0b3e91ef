"""Prometheus metrics of one service: requests, latency, render queue, synthesis cache, frames,
and the process's own (CPU, memory, open files, start time: ``process_*``; Python's GC and
version: ``python_*``)."""

from __future__ import annotations

from prometheus_client import (
    GC_COLLECTOR,
    PLATFORM_COLLECTOR,
    PROCESS_COLLECTOR,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
)


class Metrics:
    """Prometheus metrics of one service (its own registry, so several services can live in a test)."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        # the default registry's process, platform and GC collectors, in this registry too (they read
        # the process at each scrape; registering one in several registries is allowed)
        for collector in (PROCESS_COLLECTOR, PLATFORM_COLLECTOR, GC_COLLECTOR):
            self.registry.register(collector)
        self.requests = Counter(
            "lipsync_requests_total",
            "Requests by endpoint, protocol and status",
            ["endpoint", "protocol", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "lipsync_request_seconds",
            "Request latency by endpoint and protocol",
            ["endpoint", "protocol"],
            registry=self.registry,
            buckets=(0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60),
        )
        self.render_queue = Gauge(
            "lipsync_render_queue_length", "Renders waiting or running", registry=self.registry
        )
        self.synthesis_cache = Counter(
            "lipsync_synthesis_cache_total", "Synthesis cache look-ups", ["result"], registry=self.registry
        )
        self.frames_rendered = Counter(
            "lipsync_frames_rendered_total", "Video frames rendered", registry=self.registry
        )

    def observe(self, endpoint: str, protocol: str, status: int | str, seconds: float) -> None:
        self.requests.labels(endpoint, protocol, str(status)).inc()
        self.latency.labels(endpoint, protocol).observe(seconds)

