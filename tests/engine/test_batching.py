"""Dynamic batching: concurrent callers get their own rows, identical to unbatched calls; backpressure."""

import threading
import time

import numpy as np
import pytest
from diffnav_server.engine import Engine, OverloadedError, Pose, Scan
from diffnav_server.engine.batcher import DenoiseBatcher
from diffnav_server.registry import Registry
from repo_paths import NAV2_MAPS

from diffnav.maps import OccupancyMap, load_ros_yaml


def _requests():
    rng = np.random.default_rng(0)
    maps = [
        load_ros_yaml(NAV2_MAPS / "depot.yaml"),
        OccupancyMap(rng.random((50, 70)) < 0.1, 0.1, -2.0, 3.0),
    ]
    for i in range(10):  # localize and plan, two maps, different sizes and seeds
        scan = Scan(rng.uniform(0.3, 5.0, 64 + 8 * i))
        if i % 3 == 0:
            yield lambda e, m=maps[i % 2], s=scan, i=i: e.localize(m, s, num_samples=5 + i, steps=3, seed=i)
        else:
            yield lambda e, m=maps[i % 2], s=scan, i=i: e.plan(
                m, s, Pose(2, 1, 0), num_samples=3 + i, steps=3, seed=i
            )


def test_batched_results_equal_unbatched_ones(tiny_models_dir, tmp_path):
    requests = list(_requests())
    direct = Engine.from_dirs(tiny_models_dir, tmp_path / "a", batching=False)
    expected = [request(direct) for request in requests]
    direct.close()
    batched = Engine.from_dirs(tiny_models_dir, tmp_path / "b", batch_delay_ms=200.0)
    for request in requests[:2]:
        request(batched)  # encode both maps first, so the requests below sample at the same time
    results = [None] * len(requests)
    start = threading.Barrier(len(requests))

    def worker(i):
        start.wait()
        results[i] = requests[i](batched)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(len(requests))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stats = batched.stats()["denoiser"]
    batched.close()
    assert max(stats["requests_per_call"]) > 1  # calls were actually stacked
    # Equal up to float32 rounding: ONNX Runtime's MatMul kernels may sum a row in another order
    # when it sits in a taller stack of rows (the exported U-Net is one MatMul over all B * N rows),
    # and GridSample's coordinates are normalized by the width of the call's map atlas, which grows
    # with the maps stacked. 0.1 mm on maps of 30 m: a few float32 steps; a wrong row is metres off.
    for got, want in zip(results, expected, strict=True):
        assert type(got) is type(want)
        poses = (lambda r: [*r.path, r.start]) if hasattr(want, "path") else (lambda r: [r.pose])
        got_xy = np.array([[p.x, p.y, p.theta] for p in poses(got)])
        want_xy = np.array([[p.x, p.y, p.theta] for p in poses(want)])
        np.testing.assert_allclose(got_xy, want_xy, rtol=0, atol=1e-4)


def _localizer(tiny_models_dir):
    """The tiny localizer and the features of one encoded (empty) map."""
    registry = Registry(tiny_models_dir)
    registry.rescan()
    model = registry.get("localizer@test")
    outputs = model.encoder.run({"occupancy": np.zeros((1, 1, 64, 64), np.float32)})
    return model, dict(zip(model.encoder.output_names, outputs, strict=True))


def _feeds(rows: int, seed: int) -> dict:
    """A localizer denoiser call's row inputs: `rows` random poses and scans on map 0."""
    rng = np.random.default_rng(seed)
    return {
        "x": rng.normal(0, 0.5, (rows, 1, 3)).astype(np.float32),
        "sigma": np.ones(rows, np.float32),
        "scan": rng.uniform(0.2, 2.0, (rows, 64)).astype(np.float32),
        "map_index": np.zeros(rows, np.int64),
    }


class _SlowDenoiser:
    """A real denoiser graph that takes at least 50 ms per call."""

    def __init__(self, graph):
        self.graph = graph

    def run(self, feeds):
        time.sleep(0.05)
        return self.graph.run(feeds)


def test_full_queue_rejects_quickly(tiny_models_dir):
    model, features = _localizer(tiny_models_dir)
    feeds = _feeds(2, 0)
    model.denoiser = _SlowDenoiser(model.denoiser)
    batcher = DenoiseBatcher(max_batch=2, max_delay_s=0.0, max_queue=2)
    outcomes = []

    def call():
        try:
            outcomes.append(batcher.run(model, feeds, features, "map").shape)
        except OverloadedError as e:
            outcomes.append(e)

    threads = [threading.Thread(target=call) for _ in range(8)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    batcher.close()
    rejected = [o for o in outcomes if isinstance(o, OverloadedError)]
    assert rejected and all(e.http_status == 429 and e.retry_after > 0 for e in rejected)
    assert [o for o in outcomes if not isinstance(o, OverloadedError)] == [(2, 1, 3)] * (8 - len(rejected))
    assert batcher.stats()["queue_rejections"] == len(rejected)
    assert time.perf_counter() - t0 < 0.05 * (8 - len(rejected)) + 1.0  # the rejected did not wait their turn


@pytest.mark.parametrize(("max_batch", "most_requests"), [(1, 1), (6, 2)])
def test_max_batch_bounds_rows_per_call(tiny_models_dir, max_batch, most_requests):
    """Four callers of 3 rows, all sampling at once (inside `caller()` before any submits): stacks
    hold at most max_batch rows, and a call over max_batch still runs, alone."""
    model, features = _localizer(tiny_models_dir)
    calls = [_feeds(3, seed) for seed in range(4)]
    batcher = DenoiseBatcher(max_batch=max_batch, max_delay_s=5.0)  # only the row bound ends a wait
    inside = threading.Barrier(4)
    results = [None] * 4

    def worker(i):
        with batcher.caller():
            inside.wait()
            results[i] = batcher.run(model, calls[i], features, "map")

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    batcher.close()
    stats = batcher.stats()
    assert stats["denoiser_rows"] == 4 * 3
    assert max(stats["requests_per_call"]) == most_requests
    for got, feeds in zip(results, calls, strict=True):
        np.testing.assert_allclose(got, model.denoiser.run(feeds | features)[0], rtol=0, atol=1e-5)
