"""Admission control: a bounded wait to start, and deadlines met by doing less (contract "deadlines").

Why: without it every request entered the engine at once and shared its cores, so under overload
all of them got slow together (64 clients of 256 x 15 plans: 10-55 s each, nothing refused). Here
the engine runs at most `capacity` samples of localizes and plans at once; the rest wait in a queue.
A request's wait is estimated as the work ahead of it (sample-steps queued, plus what is left of the
running ones) over the measured throughput (sample-steps per busy second); one whose wait passes
the bound is refused at once with 503 and Retry-After = that wait, and one that still has not
started when the bound is up is refused then.

Sessions come first: session creation queues ahead of one-off localizes and plans and may also use
a reserve of samples beyond the capacity that one-off requests never get (a robot starting up is
not kept waiting behind big plans), and replans do not queue at all (a warm start is one cheap
denoising step, and a robot is waiting on it).

Deadlines: a cost model per (operation, model), the EWMA of seconds per sample-step measured on
answers plus the EWMA of the fixed part (preparing and selecting, from the engine's timing_ms),
predicts a request's time. When its wait plus that time does not fit the deadline, it runs with
fewer steps first (a step costs the same whatever their number, so the prediction holds, where
fewer samples still pay each step's fixed cost), then fewer samples, down to MIN_STEPS x
MIN_SAMPLES, and says so in `degraded`; when even that cannot fit, a 503 at once.
"""

import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from diffnav_server.engine.errors import OverloadedError

SESSION, ONE_OFF = 0, 1  # queue priorities: lower starts first
QUEUED = {"open_session": SESSION, "localize": ONE_OFF, "plan": ONE_OFF}
MIN_STEPS = 1
MIN_SAMPLES = 8
SAFETY = 0.8  # a degraded request aims at this share of the time it has left
ALPHA = 0.2  # EWMA weight of the newest measurement
DECAY = 0.8  # throughput: weight of the past per completion


class Ewma:
    def __init__(self):
        self.value: float | None = None

    def add(self, x: float) -> None:
        self.value = x if self.value is None else (1 - ALPHA) * self.value + ALPHA * x


@dataclass
class Cost:
    """One (operation, model)'s measured cost: seconds = fixed + per_unit * samples * steps."""

    per_unit: Ewma = field(default_factory=Ewma)
    fixed: Ewma = field(default_factory=Ewma)

    def seconds(self, units: float) -> float | None:
        if self.per_unit.value is None:
            return None
        return (self.fixed.value or 0.0) + self.per_unit.value * units


@dataclass(eq=False)
class Ticket:
    """One request in the queue or in the engine."""

    priority: int
    seq: int
    rows: int  # samples
    units: float  # sample-steps
    started: float | None = None


@dataclass
class Work:
    """What a request runs with: its engine kwargs (sizes maybe reduced) and what it gave up."""

    kwargs: dict
    admission: "Admission | None" = None  # None: not a queued request
    key: tuple = ()  # (operation, model), for the cost model
    units: float = 0.0  # sample-steps it runs
    started: float = 0.0
    degraded: dict | None = None

    def report(self, result):
        """The engine's answer: teaches the cost model, and is marked with `degraded` (which the
        answer's dict reads) when it was."""
        if self.admission is not None:
            self.admission.measured(self, result)
        if self.degraded is not None:
            answer(result).degraded = self.degraded
        return result


def answer(result):
    """The result object of an engine call (open_session returns (session id, result))."""
    return result[1] if isinstance(result, tuple) else result


def degraded_field(result) -> dict:
    """`{"degraded": {...}}` for an answer that was degraded, else nothing (the field is absent)."""
    degraded = getattr(result, "degraded", None)
    return {} if degraded is None else {"degraded": degraded}


class Admission:
    def __init__(self, max_queue_s: float, capacity: int, clock=time.monotonic):
        self.max_queue_s = max_queue_s
        self.capacity = capacity  # samples inside the engine at once (one request always fits), and
        # half as many again for session creation
        self.clock = clock
        self._cond = threading.Condition()
        self._queue: list[Ticket] = []  # by (priority, seq)
        self._running: list[Ticket] = []
        self._seq = 0
        self._costs: dict[tuple, Cost] = {}
        self._done_units = 0.0  # throughput: decayed sample-steps completed ...
        self._done_busy = 0.0  # ... over decayed seconds with something running
        self._busy_pending = 0.0
        self._mark = clock()
        self.refused = {"queue": 0, "deadline": 0}
        self.degraded = 0

    # --- estimates (under self._cond) ----------------------------------------------------------

    def throughput(self) -> float | None:
        """Sample-steps per busy second, or None before the first answer."""
        return self._done_units / self._done_busy if self._done_busy > 0 else None

    def _limit(self, ticket: Ticket) -> int:
        """Samples the engine may hold with `ticket` in it: sessions may use the reserve too."""
        return self.capacity + (self.capacity // 2 if ticket.priority == SESSION else 0)

    def _fits(self, ticket: Ticket) -> bool:
        rows = sum(t.rows for t in self._running)
        return not self._running or rows + ticket.rows <= self._limit(ticket)

    def _wait_s(self, ticket: Ticket, now: float) -> float:
        """Estimated seconds until `ticket` starts: the work ahead of it over the throughput.

        The running requests share the engine (each progresses at rate / n), so with nothing queued
        ahead the ticket starts when the first of them to end have freed its rows: one with r
        sample-steps left ends after sum(min(r_j, r)) / rate.
        """
        ahead = [t for t in self._queue if (t.priority, t.seq) < (ticket.priority, ticket.seq)]
        rate = self.throughput()
        if (not ahead and self._fits(ticket)) or rate is None:
            return 0.0
        share = rate / max(1, len(self._running))  # each running one's progress
        left = sorted((max(0.0, t.units - (now - t.started) * share), t.rows) for t in self._running)
        if ahead:
            return (sum(t.units for t in ahead) + sum(r for r, _ in left)) / rate
        busy = sum(rows for _, rows in left)
        for r, rows in left:
            busy -= rows
            if busy + ticket.rows <= self._limit(ticket):
                return sum(min(x, r) for x, _ in left) / rate
        return sum(r for r, _ in left) / rate

    def _tick(self, now: float) -> None:
        """Count the time since the last change as busy when something ran."""
        if self._running:
            self._busy_pending += now - self._mark
        self._mark = now

    def _sizes(self, key, samples: int, steps: int, seconds_left: float) -> tuple[int, int] | None:
        """The most (samples, steps) predicted to fit `seconds_left` (fewer steps first), or None."""
        cost = self._costs.get(key)
        if cost is None or cost.seconds(0) is None:
            return samples, steps  # nothing measured yet: run as asked
        fixed, per_unit = cost.seconds(0), cost.per_unit.value
        units = (SAFETY * seconds_left - fixed) / per_unit if per_unit > 0 else math.inf
        if samples * steps <= units:
            return samples, steps
        units += 1e-9  # so that 0.8 * 0.05 / 1e-3 (39.99...) buys 40
        fewer_steps = max(MIN_STEPS, min(steps, math.floor(units / samples)))
        fewer_samples = min(samples, math.floor(units / fewer_steps))
        return (fewer_samples, fewer_steps) if fewer_samples >= min(samples, MIN_SAMPLES) else None

    def _refuse(self, ticket: Ticket, reason: str, message: str, now: float):
        self.refused[reason] += 1
        wait = self._wait_s(ticket, now)
        return OverloadedError(message, retry_after=max(1.0, wait), http_status=503)

    # --- the request's path ----------------------------------------------------------------------

    @contextmanager
    def admit(self, method: str, kwargs: dict, deadline_ms: float | None, limits) -> Iterator[Work]:
        """Hold a place in the engine for one call of `method`; yields the kwargs it runs with.

        `limits` (EngineLimits): a request past max_samples/max_steps goes straight to the engine,
        which refuses it (422), rather than waiting in the queue first.
        """
        samples, steps = kwargs.get("num_samples"), kwargs.get("steps")
        if method not in QUEUED or not (
            1 <= samples <= limits.max_samples and 1 <= steps <= limits.max_steps
        ):
            yield Work(kwargs)
            return
        key = (method, kwargs.get("model"))
        arrived = self.clock()
        deadline = None if deadline_ms is None else arrived + deadline_ms / 1e3
        with self._cond:
            self._seq += 1
            ticket = Ticket(QUEUED[method], self._seq, samples, float(samples * steps))
            wait = self._wait_s(ticket, arrived)
            if wait > self.max_queue_s:
                raise self._refuse(
                    ticket,
                    "queue",
                    f"the queue is {wait:.1f} s long, over the {self.max_queue_s:g} s bound",
                    arrived,
                )
            if deadline is not None and self._sizes(key, samples, steps, deadline - arrived - wait) is None:
                raise self._refuse(
                    ticket,
                    "deadline",
                    f"not even {MIN_STEPS} step x {MIN_SAMPLES} samples fits "
                    f"{deadline_ms:g} ms behind {wait:.2f} s of queue",
                    arrived,
                )
            self._queue.append(ticket)
            self._queue.sort(key=lambda t: (t.priority, t.seq))
            try:
                sizes = self._wait_turn(ticket, key, samples, steps, arrived, deadline)
            except BaseException:
                self._queue.remove(ticket)
                self._cond.notify_all()
                raise
            self._queue.remove(ticket)
            self._tick(ticket.started)
            ticket.rows, ticket.units = sizes[0], float(sizes[0] * sizes[1])  # what it runs with
            self._running.append(ticket)
        work = Work(
            {**kwargs, "num_samples": sizes[0], "steps": sizes[1]}, self, key, ticket.units, ticket.started
        )
        if sizes != (samples, steps):
            work.degraded = {"steps": sizes[1], "num_samples": sizes[0]}
        try:
            yield work
        finally:
            self._finish(ticket)

    def _wait_turn(self, ticket, key, samples, steps, arrived, deadline) -> tuple[int, int]:
        """Block until `ticket` is first and fits; its sizes for the time left. Refuses when the queue
        bound, or the deadline's minimum, runs out first."""
        while True:
            now = self.clock()
            if self._queue[0] is ticket and self._fits(ticket):
                sizes = (samples, steps)
                if deadline is not None:
                    sizes = self._sizes(key, samples, steps, deadline - now)
                    if sizes is None:
                        raise self._refuse(ticket, "deadline", "the deadline ran out in the queue", now)
                    if sizes != (samples, steps):
                        self.degraded += 1
                ticket.started = now
                return sizes
            if now - arrived > self.max_queue_s:
                raise self._refuse(ticket, "queue", f"not started within {self.max_queue_s:g} s", now)
            self._cond.wait(max(0.0, arrived + self.max_queue_s - now) + 1e-3)

    def _finish(self, ticket: Ticket) -> None:
        with self._cond:
            now = self.clock()
            self._tick(now)
            self._running.remove(ticket)
            self._done_units = DECAY * self._done_units + ticket.units
            self._done_busy = DECAY * self._done_busy + self._busy_pending
            self._busy_pending = 0.0
            self._cond.notify_all()

    def measured(self, work: Work, result) -> None:
        """Teach the cost model one answer: its time in the engine, the fixed part from timing_ms."""
        seconds = self.clock() - work.started
        timing = answer(result).timing_ms
        fixed = max(0.0, (timing.get("total", 0.0) - timing.get("sample", 0.0)) / 1e3)
        with self._cond:
            cost = self._costs.setdefault(work.key, Cost())
            cost.fixed.add(fixed)
            cost.per_unit.add(max(0.0, seconds - fixed) / work.units)

    def stats(self) -> dict:
        with self._cond:
            rate = self.throughput()
            return {
                "queued": len(self._queue),
                "running": len(self._running),
                "throughput_sample_steps_per_s": 0.0 if rate is None else rate,
                "refused_queue": self.refused["queue"],
                "refused_deadline": self.refused["deadline"],
                "degraded": self.degraded,
            }
