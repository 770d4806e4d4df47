"""A thread-safe LRU cache bounded by bytes, with hit/miss counters.

The engine keeps two: encoded maps keyed by (model ref, map id), computed once per map
and reused by every request and session, and decoded stored maps keyed by map id.
"""

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable


class ByteLRU:
    def __init__(self, max_bytes: int, sizeof: Callable[[object], int]):
        self.max_bytes = int(max_bytes)
        self.sizeof = sizeof  # bytes an entry holds
        self.hits = self.misses = self.evictions = 0
        self.bytes = 0
        self._entries: OrderedDict[Hashable, tuple[object, int]] = OrderedDict()
        self._inflight: dict[Hashable, threading.Lock] = {}
        self._lock = threading.Lock()

    def get(self, key: Hashable):
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                self.misses += 1
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return entry[0]

    def put(self, key: Hashable, value) -> None:
        """Insert (or replace) and evict least recently used entries down to max_bytes.

        An entry larger than the whole budget is not kept.
        """
        n = int(self.sizeof(value))
        with self._lock:
            old = self._entries.pop(key, None)
            if old is not None:
                self.bytes -= old[1]
            if n > self.max_bytes:
                return
            self._entries[key] = (value, n)
            self.bytes += n
            while self.bytes > self.max_bytes:
                _, (_, evicted) = self._entries.popitem(last=False)
                self.bytes -= evicted
                self.evictions += 1

    def get_or_compute(self, key: Hashable, compute: Callable[[], object]):
        """The cached value, or compute it once even when several threads miss at the same time."""
        value = self.get(key)
        if value is not None:
            return value
        with self._lock:
            gate = self._inflight.setdefault(key, threading.Lock())
        with gate:
            with self._lock:
                entry = self._entries.get(key)
            if entry is not None:  # another thread computed it while we waited
                return entry[0]
            try:
                value = compute()
                self.put(key, value)
            finally:
                with self._lock:
                    self._inflight.pop(key, None)
        return value

    def discard(self, predicate: Callable[[Hashable], bool]) -> int:
        """Drop every entry whose key matches; return how many."""
        with self._lock:
            keys = [k for k in self._entries if predicate(k)]
            for k in keys:
                self.bytes -= self._entries.pop(k)[1]
        return len(keys)

    def cached_keys(self) -> list:
        """The cached keys, least recently used first."""
        with self._lock:
            return list(self._entries)

    def __contains__(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._entries

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)

    def stats(self) -> dict:
        with self._lock:
            return {
                "hits": self.hits,
                "misses": self.misses,
                "evictions": self.evictions,
                "bytes": self.bytes,
                "entries": len(self._entries),
                "max_bytes": self.max_bytes,
            }
