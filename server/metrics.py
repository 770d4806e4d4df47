"""Prometheus metrics: per-endpoint request counts and latencies for both transports, plus
the engine's own counters (denoiser calls, batch sizes, map cache, sessions) read from
`engine.stats()` at scrape time, so the engine needs no prometheus code of its own.
"""

import re
from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily

LATENCY_BUCKETS = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)


def flatten_stats(stats: dict, prefix: str = "") -> dict[str, float]:
    """Nested engine stats -> {metric_name: value} for every numeric leaf (bools and others skipped)."""
    flat = {}
    for key, value in stats.items():
        name = re.sub(r"[^a-zA-Z0-9_]", "_", f"{prefix}{key}")
        if isinstance(value, dict):
            flat.update(flatten_stats(value, f"{name}_"))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            flat[name] = float(value)
    return flat


class EngineStatsCollector:
    """Exposes each numeric leaf of engine.stats() as the gauge `diffnav_engine_<path>`."""

    def __init__(self, read_stats: Callable[[], dict]):
        self._read_stats = read_stats

    def collect(self):
        for name, value in sorted(flatten_stats(self._read_stats()).items()):
            yield GaugeMetricFamily(f"diffnav_engine_{name}", f"engine.stats() {name}", value=value)


class Metrics:
    """The server's registry: one per server, so several servers can live in one process."""

    def __init__(self, read_stats: Callable[[], dict]):
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "diffnav_requests",
            "Requests answered, by transport, endpoint and status.",
            ["transport", "endpoint", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "diffnav_request_duration_seconds",
            "Request latency in the server.",
            ["transport", "endpoint"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.registry.register(EngineStatsCollector(read_stats))

    def observe(self, transport: str, endpoint: str, status: str, seconds: float) -> None:
        self.requests.labels(transport, endpoint, status).inc()
        self.latency.labels(transport, endpoint).observe(seconds)
