"""Dynamic batching of denoiser calls across concurrent requests, sessions and maps.

Each request thread calls `run(...)` with its own rows; one worker thread (a GroupRunner
whose groups are stacked calls) stacks the pending calls of the same model into one graph
call (feature maps stacked along M, each request's `map_index` offset into the stack) and
hands every caller back its own rows. The worker waits for more calls at most `max_delay_s`
after the first, and not at all once every caller that is sampling right now has a call
queued; a lone caller with an idle worker runs its call on its own thread (no hand-off, no
delay). A full queue rejects at once with OverloadedError: backpressure, not growth.
"""

import time
from collections import Counter, deque
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from diffnav_server.engine.groups import GroupRunner

ROW_INPUTS = ("x", "sigma", "scan", "goal")  # per-sample inputs stacked along B (map_index apart)


@dataclass
class DenoiseCall:
    """One request's rows for a denoiser call, and the encoded maps they read."""

    model: object  # registry.LoadedModel
    feeds: dict[str, np.ndarray]  # row inputs, map_index (B,) into `features`
    features: dict[str, np.ndarray]  # loc_features (M, ...) [, plan_features]
    features_key: object  # identity of `features` (e.g. (model ref, map id)): equal keys share rows of M
    rows: int


def stack_calls(calls: list[DenoiseCall]) -> tuple[dict[str, np.ndarray], list[slice]]:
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


class DenoiseBatcher(GroupRunner):
    def __init__(self, max_batch: int = 1024, max_delay_s: float = 0.002, max_queue: int = 256):
        self.max_batch = max_batch  # most rows (samples) in one stacked call
        self.max_delay_s = max_delay_s  # longest a call waits for others to join its batch
        self.rows = 0
        self.requests_per_call: Counter[int] = Counter()
        self._active = 0  # callers inside `caller()`: how many may still submit
        super().__init__(self._stacked_call, max_batch, max_queue, workers=1, name="denoiser")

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
                if self._pending:  # the worker may be waiting for this caller's next call
                    self._cond.notify_all()

    def run(self, model, feeds: dict, features: dict, features_key) -> np.ndarray:
        """The model's denoised rows for these feeds, computed in a stacked call."""
        return super().run(DenoiseCall(model, feeds, features, features_key, rows=len(feeds["x"])))

    def _inline_ok(self) -> bool:
        return super()._inline_ok() and self._active <= 1  # others sampling: their calls may join

    def _select(self) -> list:
        """Wait (at most max_delay_s) for every active caller's call, then take the calls of the
        first one's model up to max_batch rows."""
        deadline = time.monotonic() + self.max_delay_s
        while True:
            waiting = len(self._pending)
            rows = sum(i.request.rows for i in self._pending)
            left = deadline - time.monotonic()
            if waiting >= self._active or rows >= self.max_batch or left <= 0 or self._closed:
                break
            self._cond.wait(left)
        model = self._pending[0].request.model
        batch, rows, rest = [], 0, deque()
        while self._pending:
            item = self._pending.popleft()
            call = item.request
            if call.model is model and (not batch or rows + call.rows <= self.max_batch):
                batch.append(item)
                rows += call.rows
            else:
                rest.append(item)
        self._pending.extendleft(reversed(rest))
        return batch

    @staticmethod
    def _stacked_call(calls: list[DenoiseCall]) -> list[np.ndarray]:
        """One graph call for all the calls; each gets its own rows."""
        feeds, slices = stack_calls(calls)
        (denoised,) = calls[0].model.denoiser.run(feeds)
        return [denoised[rows] for rows in slices]

    def _finished(self, group: list) -> None:
        self.rows += sum(i.request.rows for i in group)
        self.requests_per_call[len(group)] += 1

    def stats(self) -> dict:
        return {
            "denoiser_calls": self.groups,
            "denoiser_rows": self.rows,
            "queue_rejections": self.rejected,
            "queue_depth": len(self._pending),
            "requests_per_call": dict(self.requests_per_call),
        }
