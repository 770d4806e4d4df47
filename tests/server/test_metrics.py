"""engine.stats() -> Prometheus gauges: every numeric leaf, named by its path."""

from diffnav_server.metrics import Metrics, flatten_stats
from prometheus_client import generate_latest

STATS = {
    "map_cache": {"hits": 3, "misses": 1},
    "denoiser": {"requests_per_call": {1: 5, 32: 2}},
    "sessions": {"open": 2},
    "ready": True,
    "backend": "onnx",
    "models": 2,
}


def test_flatten_keeps_numeric_leaves_only():
    assert flatten_stats(STATS) == {
        "map_cache_hits": 3.0,
        "map_cache_misses": 1.0,
        "denoiser_requests_per_call_1": 5.0,
        "denoiser_requests_per_call_32": 2.0,
        "sessions_open": 2.0,
        "models": 2.0,
    }


def test_registry_exposes_requests_and_engine_stats():
    metrics = Metrics(lambda: STATS)
    metrics.observe("grpc", "Plan", "OK", 0.004)
    metrics.observe("grpc", "Plan", "OK", 0.030)
    text = generate_latest(metrics.registry).decode()
    assert 'diffnav_requests_total{endpoint="Plan",status="OK",transport="grpc"} 2.0' in text
    assert 'diffnav_request_duration_seconds_bucket{endpoint="Plan",le="0.005",transport="grpc"} 1.0' in text
    assert "diffnav_engine_map_cache_hits 3.0" in text and "diffnav_engine_sessions_open 2.0" in text
    assert "backend" not in text and "ready" not in text
