"""Run concurrent requests' work as groups: worker threads take the requests queued since
their last group and hand each caller its own result.

The warm-started replans of many robots are each a few dozen small numpy operations around
one 1-row denoiser call; done one by one, 32 robots pay those operations (and the GIL
hand-offs between their threads) 32 times. Grouped, each operation runs once over all the
rows. There is no delay: a lone caller with an idle runner runs its group of one on its own
thread (no hand-off), and callers that arrive while groups run form the next one. `workers`
groups may run at once, so that one group's graph call (which releases the GIL) overlaps
another's numpy work. A full queue rejects at once with OverloadedError. Subclasses choose
what a group is (`_select`), when a caller may run alone (`_inline_ok`) and what a caller's
arrival counts (`_arriving`); the denoiser batcher (diffnav_server.engine.batcher) is one.
"""

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from diffnav_server.engine.errors import OverloadedError


@dataclass
class _Item:
    request: object
    done: threading.Event = field(default_factory=threading.Event)
    result: object = None
    error: BaseException | None = None


class GroupRunner:
    def __init__(
        self,
        process: Callable[[list], list],
        max_group: int = 256,
        max_queue: int = 256,
        workers: int = 2,
        name: str = "replan",
    ):
        self.process = process  # requests -> their results, in order (thread-safe)
        self.max_group = max_group  # most requests in one group
        self.max_queue = max_queue  # most requests waiting; beyond, OverloadedError
        self.workers = workers  # groups that may run at the same time
        self.name = name  # in error messages and thread names
        self.groups = self.requests = self.rejected = 0
        self._pending: deque[_Item] = deque()
        self._running = 0  # groups running now (on a worker or inline)
        self._closed = False
        self._cond = threading.Condition()
        self._threads = [
            threading.Thread(target=self._loop, name=f"{name}-group-{i}", daemon=True) for i in range(workers)
        ]
        for thread in self._threads:
            thread.start()

    def run(self, request):
        """This request's result, computed in a group with the requests queued beside it."""
        item = _Item(request)
        with self._cond:
            self._arriving()
            if self._closed:
                raise OverloadedError("the engine is shutting down", retry_after=1.0, http_status=503)
            inline = self._inline_ok()
            if inline:
                self._running += 1
            elif len(self._pending) >= self.max_queue:
                self.rejected += 1
                raise OverloadedError(f"{self.name} queue is full", retry_after=1.0)
            else:
                self._pending.append(item)
                self._cond.notify_all()
        if inline:
            self._run([item])
        item.done.wait()
        if item.error is not None:
            raise item.error
        return item.result

    def _arriving(self) -> None:
        """Bookkeeping as a caller enters `run` (under _cond)."""

    def _inline_ok(self) -> bool:
        """Whether a new caller may run its group of one now, on its own thread (under _cond)."""
        return self._running < self.workers and not self._pending

    def _select(self) -> list[_Item]:
        """Pop the next group off the queue (under _cond, with a request pending)."""
        return [self._pending.popleft() for _ in range(min(self.max_group, len(self._pending)))]

    def _finished(self, group: list[_Item]) -> None:
        """Bookkeeping after a group (under _cond)."""

    def _run(self, group: list[_Item]) -> None:
        """Process one group (the caller has counted it in _running); a failing group is retried
        one request at a time, so that one request's error reaches that caller only."""
        try:
            results = self.process([i.request for i in group])
            for item, result in zip(group, results, strict=True):
                item.result = result
        except Exception as e:
            if len(group) == 1:
                group[0].error = e
            else:
                for item in group:
                    try:
                        (item.result,) = self.process([item.request])
                    except Exception as one:
                        item.error = one
        with self._cond:
            self._running -= 1
            self.groups += 1
            self.requests += len(group)
            self._finished(group)
            if self._pending:  # a needless wake-up is a context switch that delays some caller
                self._cond.notify_all()
        for item in group:
            item.done.set()

    def _take(self) -> list[_Item] | None:
        with self._cond:
            while (self._running >= self.workers or not self._pending) and not self._closed:
                self._cond.wait()
            if self._closed and not self._pending:
                return None
            group = self._select()
            self._running += 1
            return group

    def _loop(self) -> None:
        while (group := self._take()) is not None:
            self._run(group)

    def stats(self) -> dict:
        return {
            "groups": self.groups,
            "requests": self.requests,
            "rejections": self.rejected,
            "queue_depth": len(self._pending),
        }

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        for thread in self._threads:
            thread.join(timeout=5.0)
