"""Admission control (diffnav_server.admission): the queue bound and its Retry-After, session
priority, deadlines met with fewer steps/samples or refused at once; on a live server over both
transports. The unit tests drive a fake clock, so no figure depends on this machine's speed."""

import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, field

import grpc
import httpx
import pytest
from diffnav_client import DiffnavClient
from diffnav_client.load import synthetic_scenario
from diffnav_client.proto import diffnav_pb2 as pb
from diffnav_client.proto import diffnav_pb2_grpc as pb_grpc
from diffnav_server.admission import MIN_SAMPLES, SAFETY, Admission
from diffnav_server.engine.engine import EngineLimits
from diffnav_server.engine.errors import OverloadedError

LIMITS = EngineLimits()
SCENE = synthetic_scenario()


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@dataclass
class Answer:
    """What the cost model reads from an engine answer."""

    timing_ms: dict = field(default_factory=dict)


def plan_kwargs(samples: int, steps: int, model=None) -> dict:
    return {"num_samples": samples, "steps": steps, "model": model, "seed": 0}


def measured(admission: Admission, clock: Clock, samples: int, steps: int, seconds: float, fixed_ms=0.0):
    """Run one plan that takes `seconds` on the fake clock (`fixed_ms` of it outside sampling)."""
    with admission.admit("plan", plan_kwargs(samples, steps), None, LIMITS) as work:
        clock.now += seconds
        total = seconds * 1e3
        work.report(Answer({"total": total, "sample": total - fixed_ms}))


def trained(capacity: int = 1000, max_queue_s: float = 1.0) -> tuple[Admission, Clock]:
    """An admission whose cost model and throughput have seen one 100 x 10 plan take 1 s:
    1 ms per sample-step, 1000 sample-steps per busy second."""
    clock = Clock()
    admission = Admission(max_queue_s, capacity, clock)
    measured(admission, clock, 100, 10, 1.0)
    return admission, clock


def test_throughput_and_cost_are_measured():
    admission, clock = trained()
    assert admission.throughput() == pytest.approx(1000.0)
    measured(admission, clock, 100, 10, 0.5, fixed_ms=100.0)  # faster now, 0.1 s of it fixed
    assert 1000.0 < admission.throughput() < 2000.0  # decayed toward 2000 / s, not jumping there
    stats = admission.stats()
    assert (stats["queued"], stats["running"]) == (0, 0)


def test_the_queue_bound_refuses_at_once_with_a_retry_after_from_the_queue():
    admission, clock = trained(capacity=1000, max_queue_s=1.0)
    waits = []
    for steps in (3, 6):
        with ExitStack() as held:
            # fills the capacity: 1000 samples x (3 or 6) steps, just started
            held.enter_context(admission.admit("plan", plan_kwargs(1000, steps), None, LIMITS))
            rate = admission.throughput()
            expected_wait = 1000 * steps / rate  # its sample-steps over the measured throughput
            started = time.monotonic()
            with (
                pytest.raises(OverloadedError) as refused,
                admission.admit("plan", plan_kwargs(10, 10), None, LIMITS),
            ):
                pass
            assert time.monotonic() - started < 1.0  # at once, not after waiting out the bound
            assert refused.value.http_status == 503
            assert refused.value.retry_after == pytest.approx(expected_wait)
            waits.append(refused.value.retry_after)
            clock.now += 1.0  # a second later the running plan has done `rate` of its sample-steps
            with (
                pytest.raises(OverloadedError) as later,
                admission.admit("plan", plan_kwargs(10, 10), None, LIMITS),
            ):
                pass
            assert later.value.retry_after == pytest.approx(expected_wait - 1.0)
    assert all(wait > 1.0 for wait in waits)  # past the 1 s bound
    assert admission.stats()["refused_queue"] == 4


def test_the_wait_is_until_enough_samples_are_free():
    """Two running plans share the engine: a new one that needs the rows of one of them waits for
    the one closer to its end (processor sharing: 2 x its 1000 sample-steps), not for both."""
    admission, _ = trained(capacity=1000, max_queue_s=1.5)
    rate = admission.throughput()
    with ExitStack() as held:
        held.enter_context(admission.admit("plan", plan_kwargs(500, 2), None, LIMITS))  # 1000 left
        held.enter_context(admission.admit("plan", plan_kwargs(500, 6), None, LIMITS))  # 3000 left
        with (
            pytest.raises(OverloadedError) as refused,
            admission.admit("plan", plan_kwargs(400, 1), None, LIMITS),
        ):
            pass
        assert refused.value.retry_after == pytest.approx(2 * 1000 / rate)
        with (
            pytest.raises(OverloadedError) as whole,
            admission.admit("plan", plan_kwargs(1000, 1), None, LIMITS),
        ):
            pass  # needs every row: waits for both
        assert whole.value.retry_after == pytest.approx((1000 + 3000) / rate)


def test_a_request_that_fits_starts_at_once_beside_others():
    admission, _ = trained(capacity=1000)
    with ExitStack() as held:
        held.enter_context(admission.admit("plan", plan_kwargs(500, 50), None, LIMITS))
        with admission.admit("plan", plan_kwargs(500, 50), None, LIMITS) as work:  # 1000 samples: fits
            assert work.kwargs["num_samples"] == 500 and work.degraded is None
        assert admission.stats()["running"] == 1


def run_in_thread(admission, method, kwargs, order, name):
    def run():
        with admission.admit(method, kwargs, None, LIMITS):
            order.append(name)

    thread = threading.Thread(target=run)
    thread.start()
    return thread


def wait_queued(admission, n):
    end = time.monotonic() + 10
    while admission.stats()["queued"] < n:
        assert time.monotonic() < end, "requests did not queue"
        time.sleep(0.01)


def test_sessions_start_before_one_off_requests_and_replans_do_not_queue():
    admission, _ = trained(capacity=1000, max_queue_s=30.0)
    order: list[str] = []
    with ExitStack() as held:
        held.enter_context(admission.admit("localize", plan_kwargs(1000, 1), None, LIMITS))
        threads = [run_in_thread(admission, "plan", plan_kwargs(1000, 1), order, "plan")]
        wait_queued(admission, 1)
        threads.append(run_in_thread(admission, "open_session", plan_kwargs(1000, 1), order, "session"))
        wait_queued(admission, 2)
        with admission.admit("replan", {}, None, LIMITS) as work:  # the engine is full, the queue too
            order.append("replan")
            assert work.kwargs == {}
        assert admission.stats()["queued"] == 2
    for thread in threads:
        thread.join(10)
    assert order == ["replan", "session", "plan"]


def test_session_creation_has_a_reserve_beyond_the_capacity():
    admission, _ = trained(capacity=1000, max_queue_s=0.5)
    with ExitStack() as held:
        held.enter_context(admission.admit("plan", plan_kwargs(1000, 5), None, LIMITS))  # 5 s of work
        with pytest.raises(OverloadedError), admission.admit("plan", plan_kwargs(64, 5), None, LIMITS):
            pass  # a one-off waits behind the full engine: past the bound
        with admission.admit("open_session", plan_kwargs(400, 5), None, LIMITS) as work:
            assert work.kwargs["num_samples"] == 400  # in the reserve, at once
            with (
                pytest.raises(OverloadedError),
                admission.admit("open_session", plan_kwargs(200, 5), None, LIMITS),
            ):
                pass  # the reserve (500) is used up


def test_requests_the_engine_refuses_skip_the_queue():
    """Past the engine's limits a request goes straight to the engine's 422, even when full."""
    admission, _ = trained(capacity=1000, max_queue_s=0.0)
    with ExitStack() as held:
        held.enter_context(admission.admit("plan", plan_kwargs(1000, 10), None, LIMITS))
        for samples, steps in ((LIMITS.max_samples + 1, 5), (64, LIMITS.max_steps + 1)):
            with admission.admit("plan", plan_kwargs(samples, steps), 1.0, LIMITS) as work:
                assert (work.kwargs["num_samples"], work.kwargs["steps"]) == (samples, steps)


@pytest.mark.parametrize(
    "deadline_ms, samples, steps",
    [(2000, 100, 10), (500, 100, 10), (200, 64, 10), (50, 100, 10), (20, 256, 5), (10, 4, 10)],
)
def test_a_deadline_is_met_with_fewer_steps_then_fewer_samples(deadline_ms, samples, steps):
    admission, _ = trained()  # 1 ms per sample-step, nothing fixed
    with admission.admit("plan", plan_kwargs(samples, steps), deadline_ms, LIMITS) as work:
        s, t = work.kwargs["num_samples"], work.kwargs["steps"]

    def fits(samples_, steps_):
        return samples_ * steps_ * 1e-3 <= SAFETY * deadline_ms / 1e3

    if fits(samples, steps):
        assert (s, t) == (samples, steps) and work.degraded is None
        return
    assert work.degraded == {"steps": t, "num_samples": s}
    assert fits(s, t) and s >= min(samples, MIN_SAMPLES) and t >= 1
    assert t == 1 or s == samples  # steps give first; samples only once at one step
    assert s == samples or not fits(s + 1, t)  # the most that fits
    assert t == steps or not fits(s, t + 1)


def test_a_deadline_counts_the_queue_wait_and_the_fixed_cost():
    admission, clock = trained(capacity=1000, max_queue_s=5.0)
    measured(admission, clock, 100, 10, 1.0, fixed_ms=0.0)
    with ExitStack() as held:
        held.enter_context(admission.admit("plan", plan_kwargs(1000, 1), None, LIMITS))  # 1 s of work ahead
        with (
            pytest.raises(OverloadedError) as refused,
            admission.admit("plan", plan_kwargs(100, 10), 900, LIMITS),
        ):  # 1 s of queue leaves no room in 0.9 s
            pass
        assert refused.value.http_status == 503 and refused.value.retry_after == pytest.approx(1.0)
    assert admission.stats()["refused_deadline"] == 1


def test_a_deadline_below_the_minimum_is_refused_at_once():
    admission, _ = trained()
    tiny = (MIN_SAMPLES - 1) * 1e-3 / SAFETY * 1e3  # ms: 1 step of MIN_SAMPLES does not fit
    with (
        pytest.raises(OverloadedError) as refused,
        admission.admit("plan", plan_kwargs(64, 10), tiny, LIMITS),
    ):
        pass
    assert refused.value.http_status == 503 and refused.value.retry_after >= 1.0


def test_without_a_measured_cost_a_deadline_runs_as_asked():
    admission = Admission(1.0, 1000, Clock())
    with admission.admit("plan", plan_kwargs(64, 5), 1.0, LIMITS) as work:
        assert work.kwargs["num_samples"] == 64 and work.degraded is None


# --- a live server ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained_server(server, rest):
    """The shared server, its cost model taught by a few plans and localizes of the asked size."""
    map_id = rest.put_map(SCENE["map"]).map_id
    for _ in range(3):
        rest.plan(map_id, SCENE["scan"], SCENE["goal"], num_samples=64, steps=20, seed=0)
        rest.localize(map_id, SCENE["scan"], num_samples=64, steps=20, seed=0)
    return map_id


def test_live_deadlines_degrade_or_refuse_on_both_transports(server, rest, trained_server):
    map_id = trained_server
    answer = rest.plan(map_id, SCENE["scan"], SCENE["goal"], num_samples=64, steps=20, seed=0)
    assert answer.degraded is None
    body = {"map_id": map_id, "scan": SCENE["scan"], "goal": SCENE["goal"], "num_samples": 1024, "steps": 100}
    big = httpx.post(f"{server.url}/v1/plan", json=body, timeout=60).json()
    assert "degraded" not in big  # absent, not null, when not degraded
    # ask for 1024 x 100 (~80x the work measured) within about 2x the time of one 64 x 20 plan
    deadline = max(1.0, 2 * answer.timing_ms["total"])
    r = httpx.post(f"{server.url}/v1/plan", json={**body, "deadline_ms": deadline}, timeout=60)
    assert r.status_code in (200, 503), r.text
    if r.status_code == 200:
        degraded = r.json()["degraded"]
        assert degraded["steps"] * degraded["num_samples"] < 1024 * 100
        assert r.json()["path"]
    else:
        assert int(r.headers["Retry-After"]) >= 1 and r.json()["error"]["code"] == "unavailable"
    with DiffnavClient(server.grpc, transport="grpc") as grpc_client:
        over_grpc = grpc_client.localize(
            map_id, SCENE["scan"], num_samples=1024, steps=100, deadline_ms=deadline
        )
        assert over_grpc.degraded is not None
        assert over_grpc.degraded["steps"] * over_grpc.degraded["num_samples"] < 1024 * 100


def test_live_an_impossible_deadline_is_a_503_with_retry_after(server, trained_server):
    body = {"map_id": trained_server, "scan": SCENE["scan"], "goal": SCENE["goal"], "deadline_ms": 1e-3}
    r = httpx.post(f"{server.url}/v1/plan", json=body, timeout=30)
    assert r.status_code == 503 and int(r.headers["Retry-After"]) >= 1
    assert r.json()["error"]["code"] == "unavailable"
    with grpc.insecure_channel(server.grpc) as channel:
        request = pb.LocalizeRequest(map_id=trained_server, scan=pb.Scan(ranges=[1.0] * 64), deadline_ms=1e-3)
        with pytest.raises(grpc.RpcError) as refused:
            pb_grpc.NavigationStub(channel).Localize(request, timeout=30)
    assert refused.value.code() == grpc.StatusCode.UNAVAILABLE
    assert int(dict(refused.value.trailing_metadata())["retry-after"]) >= 1


@pytest.mark.parametrize("deadline", [0, -5, 600_001, "soon", True])
def test_a_malformed_deadline_is_a_422(server, trained_server, deadline):
    body = {"map_id": trained_server, "scan": SCENE["scan"], "deadline_ms": deadline}
    r = httpx.post(f"{server.url}/v1/localize", json=body, timeout=30)
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid"
