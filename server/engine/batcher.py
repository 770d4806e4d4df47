"""Dynamic batching of denoiser calls across concurrent requests, sessions and maps.

Each request thread calls `run(...)` with its own rows; one worker thread stacks the
pending calls of the same model into one graph call (feature maps stacked along M, each
request's `map_index` offset into the stack) and hands every caller back its own rows.
The worker waits for more calls at most `max_delay_s` after the first, and not at all
once every caller that is sampling right now has a call queued; a lone caller with an
idle worker runs its call on its own thread (no hand-off, no delay). A full queue rejects
at once with OverloadedError: backpressure, not growth.
"""

import threading
import time
from collections import Counter, deque
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from diffnav_server.engine.errors import OverloadedError

ROW_INPUTS = ("x", "sigma", "scan", "goal")  # per-sample inputs stacked along B (map_index apart)


@dataclass
class _Call:
    model: object  # registry.LoadedModel
    feeds: dict[str, np.ndarray]  # row inputs, map_index (B,) into `features`
    features: dict[str, np.ndarray]  # loc_features (M, ...) [, plan_features]
    features_key: object  # identity of `features` (e.g. (model ref, map id)): equal keys share rows of M
    rows: int
    done: threading.Event = field(default_factory=threading.Event)
    result: np.ndarray | None = None
    error: BaseException | None = None


def stack_calls(calls: list[_Call]) -> tuple[dict[str, np.ndarray], list[slice]]:
    """One set of graph feeds for several calls, and each call's rows in the output."""
    feature_rows: dict[object, int] = {}
    features: dict[str, list[np.ndarray]] = {name: [] for name in calls[0].features}
    offsets, slices, start, num_maps = [], [], 0, 0
    for call in calls:
        if call.features_key not in feature_rows:
            feature_rows[call.features_key] = num_maps
            for name, value in call.features.items():
                features[name].append(value)
            num_maps += next(iter(call.features.values())).shape[0]
        offsets.append(feature_rows[call.features_key])
        slices.append(slice(start, start + call.rows))
        start += call.rows
    feeds = {
        name: np.concatenate([c.feeds[name] for c in calls]) for name in ROW_INPUTS if name in calls[0].feeds
    }
    map_index = [c.feeds["map_index"] + o for c, o in zip(calls, offsets, strict=True)]
    feeds["map_index"] = np.concatenate(map_index)
    for name, parts in features.items():
        feeds[name] = parts[0] if len(parts) == 1 else np.concatenate(parts)
    return feeds, slices


class DenoiseBatcher:
    def __init__(self, max_batch: int = 1024, max_delay_s: float = 0.002, max_queue: int = 256):
        self.max_batch = max_batch  # most rows (samples) in one stacked call
        self.max_delay_s = max_delay_s  # longest a call waits for others to join its batch
        self.max_queue = max_queue  # most calls waiting; beyond, OverloadedError
        self.calls = self.rows = self.rejected = 0
        self.requests_per_call: Counter[int] = Counter()
        self._pending: deque[_Call] = deque()
        self._active = 0  # callers inside `caller()`: how many may still submit
        self._busy = False  # a graph call is running (on the worker or inline)
        self._cond = threading.Condition()
        self._closed = False
        self._worker = threading.Thread(target=self._loop, name="denoise-batcher", daemon=True)
        self._worker.start()

    @contextmanager
    def caller(self):
        """Mark a request as sampling, so the worker knows whom it may wait for."""
        with self._cond:
            self._active += 1
        try:
            yield
        finally:
            with self._cond:
                self._active -= 1
                self._wake_worker()

    def _wake_worker(self) -> None:
        """Notify the worker (the only thread waiting on _cond) when it has calls to take: a
        needless wake-up is a context switch per replan, which on busy cores delays the caller."""
        if self._pending:
            self._cond.notify_all()

    def run(self, model, feeds: dict, features: dict, features_key) -> np.ndarray:
        """The model's denoised rows for these feeds, computed in a stacked call."""
        call = _Call(model, feeds, features, features_key, rows=len(feeds["x"]))
        with self._cond:
            if self._closed:
                raise OverloadedError("the engine is shutting down", retry_after=1.0, http_status=503)
            inline = not self._pending and not self._busy and self._active <= 1
            if inline:
                self._busy = True
            elif len(self._pending) >= self.max_queue:
                self.rejected += 1
                raise OverloadedError("denoiser queue is full", retry_after=1.0)
            else:
                self._pending.append(call)
                self._cond.notify_all()
        if inline:
            self._run([call])
        call.done.wait()
        if call.error is not None:
            raise call.error
        return call.result

    def _take_batch(self) -> list[_Call] | None:
        with self._cond:
            while (not self._pending or self._busy) and not self._closed:
                self._cond.wait()
            if self._closed and not self._pending:
                return None
            deadline = time.monotonic() + self.max_delay_s
            while True:
                waiting = len(self._pending)
                rows = sum(c.rows for c in self._pending)
                left = deadline - time.monotonic()
                if waiting >= self._active or rows >= self.max_batch or left <= 0 or self._closed:
                    break
                self._cond.wait(left)
            model = self._pending[0].model
            batch, rows, rest = [], 0, deque()
            while self._pending:
                call = self._pending.popleft()
                if call.model is model and (not batch or rows + call.rows <= self.max_batch):
                    batch.append(call)
                    rows += call.rows
                else:
                    rest.append(call)
            self._pending.extendleft(reversed(rest))
            self._busy = True
            return batch

    def _run(self, batch: list[_Call]) -> None:
        """One stacked graph call (the caller has set _busy); every call in it gets its rows or the error."""
        try:
            feeds, slices = stack_calls(batch)
            (denoised,) = batch[0].model.denoiser.run(feeds)
            for call, rows in zip(batch, slices, strict=True):
                call.result = denoised[rows]
        except Exception as e:
            for call in batch:
                call.error = e
        with self._cond:
            self._busy = False
            self.calls += 1
            self.rows += sum(c.rows for c in batch)
            self.requests_per_call[len(batch)] += 1
            self._wake_worker()
        for call in batch:
            call.done.set()

    def _loop(self) -> None:
        while (batch := self._take_batch()) is not None:
            self._run(batch)

    def stats(self) -> dict:
        return {
            "denoiser_calls": self.calls,
            "denoiser_rows": self.rows,
            "queue_rejections": self.rejected,
            "queue_depth": len(self._pending),
            "requests_per_call": dict(self.requests_per_call),
        }

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._worker.join(timeout=5.0)
