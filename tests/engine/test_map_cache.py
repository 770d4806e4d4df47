"""ByteLRU: eviction by bytes in LRU order, counters, one computation per key under concurrency."""

import threading
import time

import numpy as np
from diffnav_server.engine.map_cache import ByteLRU


def _lru(max_bytes):
    return ByteLRU(max_bytes, sizeof=lambda a: a.nbytes)


def test_evicts_least_recently_used_by_bytes():
    cache = _lru(3000)
    for key in "abc":
        cache.put(key, np.zeros(1000, np.uint8))
    assert cache.get("a") is not None  # a is now the most recent
    cache.put("d", np.zeros(1500, np.uint8))  # 4500 bytes: b then c must go
    assert [k for k in "abcd" if k in cache] == ["a", "d"]
    s = cache.stats()
    assert (s["bytes"], s["entries"], s["evictions"]) == (2500, 2, 2)
    cache.put("huge", np.zeros(4000, np.uint8))  # larger than the whole budget: not kept, nothing evicted
    assert "huge" not in cache and cache.stats()["bytes"] == 2500
    cache.put("a", np.zeros(10, np.uint8))  # replacing an entry updates the byte count
    assert cache.stats()["bytes"] == 1510


def test_counters_and_discard():
    cache = _lru(10_000)
    assert cache.get("x") is None
    cache.put(("m", "x"), np.zeros(10))
    cache.put(("m", "y"), np.zeros(10))
    assert cache.get(("m", "x")) is not None
    assert (cache.hits, cache.misses) == (1, 1)
    assert cache.discard(lambda k: k[1] == "x") == 1
    assert ("m", "x") not in cache and cache.stats()["bytes"] == 80


def test_get_or_compute_computes_once_for_concurrent_misses():
    cache = _lru(10_000)
    calls = []

    def compute():
        calls.append(1)
        time.sleep(0.05)
        return np.arange(4)

    results = [None] * 6
    threads = [
        threading.Thread(target=lambda i=i: results.__setitem__(i, cache.get_or_compute("k", compute)))
        for i in range(6)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1
    assert all(np.array_equal(r, np.arange(4)) for r in results)
