"""Grouped work: the GroupRunner's hand-off, and grouped warm starts equal one-by-one replans."""

import threading
import time

import numpy as np
import pytest
from diffnav_server.engine import Engine, Odometry, OverloadedError, Pose, Scan
from diffnav_server.engine.groups import GroupRunner

from diffnav.maps import OccupancyMap


class _Gated:
    """A process that records each group and holds every group until released."""

    def __init__(self):
        self.groups: list[list] = []
        self.release = threading.Event()
        self.running = self.most_running = 0
        self._lock = threading.Lock()

    def __call__(self, requests):
        with self._lock:
            self.groups.append(list(requests))
            self.running += 1
            self.most_running = max(self.most_running, self.running)
        self.release.wait(5.0)
        with self._lock:
            self.running -= 1
        if "bad" in requests:
            raise ValueError("bad request")
        return [f"done {r}" for r in requests]


def _submit(runner, requests):
    results = {}

    def call(r):
        try:
            results[r] = runner.run(r)
        except Exception as e:
            results[r] = e

    threads = [threading.Thread(target=call, args=(r,)) for r in requests]
    for t in threads:
        t.start()
    return threads, results


def _wait_until(condition, what: str):
    for _ in range(500):
        if condition():
            return
        time.sleep(0.01)
    raise AssertionError(f"never: {what}")


def _hold_then_queue(runner, process, first: list, queued: list) -> dict:
    """Start `first` (the process holds them running), queue `queued` behind them, release,
    and return every caller's result or error."""
    started, results = _submit(runner, first)
    _wait_until(lambda: process.running == len(first), f"{first} running")
    rest, more = _submit(runner, queued)
    _wait_until(lambda: runner.stats()["queue_depth"] == len(queued), f"{queued} queued")
    process.release.set()
    for t in started + rest:
        t.join(5.0)
    return results | more


def test_callers_that_arrive_during_a_group_form_the_next_one():
    process = _Gated()
    runner = GroupRunner(process, max_group=8, workers=1)
    results = _hold_then_queue(runner, process, ["a"], ["b", "c", "d"])  # "a" inline: the runner was idle
    assert results == {r: f"done {r}" for r in "abcd"}  # each caller its own result
    assert process.groups[0] == ["a"] and sorted(process.groups[1]) == ["b", "c", "d"]
    stats = runner.stats()
    assert (stats["groups"], stats["requests"], stats["rejections"]) == (2, 4, 0)
    runner.close()


def test_two_workers_run_two_groups_at_once():
    process = _Gated()
    runner = GroupRunner(process, max_group=8, workers=2)
    results = _hold_then_queue(runner, process, ["a", "b"], ["c", "d"])  # both slots busy: c, d queue
    assert results == {r: f"done {r}" for r in "abcd"} and process.most_running == 2
    assert sorted(map(sorted, process.groups)) == [["a"], ["b"], ["c", "d"]]
    runner.close()


def test_one_bad_request_fails_only_its_caller():
    process = _Gated()
    runner = GroupRunner(process, max_group=8, workers=1)
    results = _hold_then_queue(runner, process, ["a"], ["b", "bad", "c"])
    assert isinstance(results["bad"], ValueError)
    assert {r: results[r] for r in "abc"} == {r: f"done {r}" for r in "abc"}  # retried one by one
    runner.close()


def test_full_queue_rejects_at_once_and_closed_runner_refuses():
    process = _Gated()
    runner = GroupRunner(process, max_group=8, max_queue=2, workers=1)
    first, _ = _submit(runner, ["a"])
    _wait_until(lambda: process.running == 1, "a running")
    queued, _ = _submit(runner, ["b", "c"])
    _wait_until(lambda: runner.stats()["queue_depth"] == 2, "b, c queued")
    with pytest.raises(OverloadedError) as full:
        runner.run("d")
    assert full.value.http_status == 429 and full.value.retry_after > 0
    process.release.set()
    for t in first + queued:
        t.join(5.0)
    runner.close()
    with pytest.raises(OverloadedError) as closed:
        runner.run("e")
    assert closed.value.http_status == 503


def _sessions(engine, maps, scan):
    """Six sessions over two maps, seeded; each robot holds still or moves."""
    ids = []
    for i in range(6):
        goal = Pose(2.0 + 0.3 * i, 2.5, 0.1 * i)
        ids.append(engine.open_session(maps[i % 2], scan, goal, num_samples=4, steps=2, seed=10 + i)[0])
    return ids


def _replan_together(engine, ids, scan, odometry):
    """Every session replans once, all at the same moment (one thread per robot)."""
    results = [None] * len(ids)
    start = threading.Barrier(len(ids))

    def robot(i):
        start.wait()
        results[i] = engine.replan(ids[i], scan, odometry[i])

    threads = [threading.Thread(target=robot, args=(i,)) for i in range(len(ids))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return results


def test_grouped_replans_equal_one_by_one_replans(tiny_models_dir, tmp_path):
    rng = np.random.default_rng(0)
    maps = [
        OccupancyMap(rng.random((60, 80)) < 0.02, 0.05, -1.0, 0.5),
        OccupancyMap(np.zeros((70, 50), bool), 0.08, 0.0, 0.0),
    ]
    scan = Scan(rng.uniform(0.5, 3.0, 90))
    odometry = [Odometry(0.05 * (i % 3), 0.0, 0.02 * i) for i in range(6)]
    one_by_one = Engine.from_dirs(tiny_models_dir, tmp_path / "a", batching=False, jump_threshold=10.0)
    ids = _sessions(one_by_one, [one_by_one.put_map(m).map_id for m in maps], scan)
    expected = [[one_by_one.replan(s, scan, o) for s, o in zip(ids, odometry, strict=True)] for _ in range(3)]
    one_by_one.close()
    grouped = Engine.from_dirs(tiny_models_dir, tmp_path / "b", jump_threshold=10.0, replan_workers=1)
    ids = _sessions(grouped, [grouped.put_map(m).map_id for m in maps], scan)
    runner, process = grouped.replans, grouped.replans.process

    def held(requests):
        """A round's first replan waits for the other five to queue: they then run as one group."""
        for _ in range(5000):
            if len(requests) > 1 or runner.stats()["queue_depth"] == len(ids) - 1:
                break
            time.sleep(0.001)
        return process(requests)

    runner.process = held
    results = [_replan_together(grouped, ids, scan, odometry) for _ in range(3)]
    groups = grouped.stats()["replan_groups"]
    grouped.close()
    assert (groups["requests"], groups["groups"]) == (18, 6)  # per round: one alone, then five together
    for got_round, want_round in zip(results, expected, strict=True):
        for got, want in zip(got_round, want_round, strict=True):
            assert (got.seq, got.warm_start, got.collision_free) == (
                want.seq,
                want.warm_start,
                want.collision_free,
            )
            got_xy = np.array([[p.x, p.y, p.theta] for p in got.path])
            want_xy = np.array([[p.x, p.y, p.theta] for p in want.path])
            # float32 sums of taller stacks, carried through three rounds of cutting the path at the
            # robot's projection (a wrong row would be centimetres off)
            np.testing.assert_allclose(got_xy, want_xy, rtol=0, atol=5e-5)


def test_warm_starts_of_a_group_equal_each_alone(tiny_models_dir, tmp_path):
    """Without threads: the same requests as one group and one at a time, over two maps; their
    tracked starts too (the last request has no raster points: a real map's, tracked after)."""
    from diffnav_server.engine.replanning import WarmStart
    from diffnav_server.engine.tracking import track_prior

    engine = Engine.from_dirs(tiny_models_dir, tmp_path / "d", batching=False)
    rng = np.random.default_rng(1)
    maps = [
        OccupancyMap(rng.random((40, 40)) < 0.05, 0.1, 0.0, 0.0),
        OccupancyMap(np.zeros((30, 50), bool), 0.1, 1, 2),
    ]
    joint = engine.registry.get("joint")
    requests = []
    for i in range(5):
        occ = maps[i % 2]
        enc = engine._encoded(joint, occ.content_id(), occ)
        warm = np.column_stack([np.linspace(-0.5, 0.5, 32), np.full(32, 0.1 * i), np.zeros(32)])
        scan_n = rng.uniform(0.1, 1.0, 64).astype(np.float32)
        requests.append((joint, enc, scan_n, np.array([0.5, 0.1 * i, 0.0]), warm, warm[0], 100 + i))

    def make():
        out = []
        for i, r in enumerate(requests):
            motion = np.array([0.02 * i, 0.0, 0.1])
            tracking = (
                (track_prior(r[5], motion), engine.answers.scan_points(r[2])) if i < 4 else (None, None)
            )
            out.append(WarmStart(*r[:-1], np.random.default_rng(r[-1]), *tracking))
        return out

    together = engine.replanner.warm_starts(make())
    alone = [engine.replanner.warm_starts([r])[0] for r in make()]
    engine.close()
    for got, want in zip(together, alone, strict=True):
        np.testing.assert_allclose(got.path, want.path, rtol=0, atol=1e-5)
        assert got.ok == want.ok
        assert (got.start is None) == (want.start is None) and got.cost == pytest.approx(want.cost, abs=1e-6)
        if got.start is not None:
            np.testing.assert_allclose(got.start, want.start, rtol=0, atol=1e-6)  # float32 paths: 1e-5 apart
    assert together[4].start is None and np.isfinite([t.cost for t in together[:4]]).all()
    assert not np.allclose(together[0].path, together[2].path)  # each request its own noise and scan
