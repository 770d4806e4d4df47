"""MapLanes (the front's per-map batching of replans) against a fake `send` whose calls are answered
when the test says: who goes in which call, when it is sent, what errors reach."""

import threading
import time

import pytest
from diffnav_server.cluster.remote_engine import MapLanes
from diffnav_server.engine.errors import OverloadedError


class FakeCall:
    """A call in flight: answers each step with ("ok", step) once released (or raises `error`)."""

    def __init__(self, steps, gated: bool, error: BaseException | None = None):
        self.steps, self.error = list(steps), error
        self.released = threading.Event()
        if not gated:
            self.released.set()

    def result(self):
        assert self.released.wait(10.0), "the test never released this call"
        if self.error is not None:
            raise self.error
        return [("ok", step) for step in self.steps]


class FakeReplicas:
    """`send` of MapLanes: records every call; a gated call answers once the test sets `released`."""

    def __init__(self):
        self.calls: list[tuple[str, FakeCall]] = []
        self.gate = False
        self.error: BaseException | None = None
        self.sent = threading.Condition()

    def send(self, map_id, steps):
        call = FakeCall(steps, self.gate, self.error)
        with self.sent:
            self.calls.append((map_id, call))
            self.sent.notify_all()
        return call

    def wait_calls(self, n: int) -> None:
        with self.sent:
            got = self.sent.wait_for(lambda: len(self.calls) >= n, 10.0)
            assert got, f"{len(self.calls)} calls, wanted {n}"

    def batches(self) -> list[list]:
        return [call.steps for _, call in self.calls]


def start(lanes: MapLanes, map_id: str, step, out: dict) -> threading.Thread:
    def run():
        try:
            out[step] = lanes.run(map_id, step)
        except Exception as e:
            out[step] = e

    thread = threading.Thread(target=run)
    thread.start()
    return thread


def wait_queued(lanes: MapLanes, n: int) -> None:
    deadline = time.monotonic() + 10.0
    while lanes.stats()["queued"] < n:
        assert time.monotonic() < deadline, f"{lanes.stats()['queued']} queued, wanted {n}"
        time.sleep(0.001)


def lanes_of(replicas: FakeReplicas, max_queue: int = 100) -> MapLanes:
    return MapLanes(replicas.send, calls_per_map=1, max_group=64, max_queue=max_queue)


def one_out_with_queued(lanes: MapLanes, replicas: FakeReplicas, queued: str):
    """Map "m": a gated call of "a" out, and each of `queued` waiting behind it (its own thread)."""
    replicas.gate = True
    out: dict = {}
    threads = [start(lanes, "m", "a", out)]
    replicas.wait_calls(1)
    threads += [start(lanes, "m", step, out) for step in queued]
    wait_queued(lanes, len(queued))
    return out, threads


def test_a_lone_caller_is_sent_at_once_each_time():
    replicas = FakeReplicas()
    lanes = lanes_of(replicas)
    answers = [lanes.run("m", i) for i in range(5)]
    assert answers == [("ok", i) for i in range(5)]
    assert replicas.batches() == [[i] for i in range(5)]


def test_replans_queued_behind_a_call_go_together_as_it_returns():
    replicas = FakeReplicas()
    lanes = lanes_of(replicas)
    out, threads = one_out_with_queued(lanes, replicas, "bcd")
    assert len(replicas.calls) == 1  # one call of the map out at a time
    replicas.calls[0][1].released.set()
    replicas.wait_calls(2)  # sent as the first call returns, by the thread that awaited it
    assert replicas.batches() == [["a"], ["b", "c", "d"]]
    threads.append(start(lanes, "m", "e", out))  # "a"'s next replan waits behind the second call
    wait_queued(lanes, 1)
    replicas.gate = False
    replicas.calls[1][1].released.set()
    for thread in threads:
        thread.join(5.0)
    assert replicas.batches()[2] == ["e"]
    assert [out[s] for s in "abcde"] == [("ok", s) for s in "abcde"]
    assert lanes.stats() == {"calls": 3, "requests": 5, "rejections": 0, "queued": 0}


def test_an_error_reaches_the_callers_of_its_call_only():
    replicas = FakeReplicas()
    lanes = lanes_of(replicas)
    replicas.error = RuntimeError("replica broke")
    out, threads = one_out_with_queued(lanes, replicas, "bc")
    replicas.gate, replicas.error = False, None
    replicas.calls[0][1].released.set()
    for thread in threads:
        thread.join(5.0)
    assert isinstance(out["a"], RuntimeError) and str(out["a"]) == "replica broke"
    assert out["b"] == ("ok", "b") and out["c"] == ("ok", "c")


def test_a_call_the_handle_refuses_fails_its_callers():
    def refuse(map_id, steps):
        raise ValueError(f"no replica for {map_id}")

    lanes = MapLanes(refuse, calls_per_map=1, max_group=64, max_queue=100)
    with pytest.raises(ValueError, match="no replica for m"):
        lanes.run("m", "a")
    with pytest.raises(ValueError):  # the lane is free again: the next replan is sent, not stuck
        lanes.run("m", "b")


def test_a_full_queue_refuses_at_once_and_closed_lanes_answer_503():
    replicas = FakeReplicas()
    lanes = lanes_of(replicas, max_queue=2)
    out, threads = one_out_with_queued(lanes, replicas, "bc")
    with pytest.raises(OverloadedError, match="queue is full"):
        lanes.run("m", "d")
    assert lanes.stats()["rejections"] == 1
    lanes.close()
    with pytest.raises(OverloadedError, match="shutting down") as closed:
        lanes.run("other", "e")
    assert closed.value.http_status == 503
    replicas.gate = False
    replicas.calls[0][1].released.set()
    for thread in threads:
        thread.join(5.0)
    assert [out[s] for s in "abc"] == [("ok", s) for s in "abc"]  # what was in goes on


def test_maps_do_not_wait_for_each_other():
    replicas = FakeReplicas()
    lanes = lanes_of(replicas)
    replicas.gate = True
    out: dict = {}
    threads = [start(lanes, "m1", "a", out)]
    replicas.wait_calls(1)
    replicas.gate = False
    assert lanes.run("m2", "b") == ("ok", "b")  # m1's call is out: m2 goes on its own
    replicas.calls[0][1].released.set()
    threads[0].join(5.0)
    assert [m for m, _ in replicas.calls] == ["m1", "m2"]
