"""MapStore: content ids, persistence across restarts, torn and altered files never served."""

import numpy as np
import pytest
from diffnav_server.engine.errors import NotFoundError
from diffnav_server.engine.map_store import SUFFIX, MapStore

from diffnav.maps import OccupancyMap


def _map(seed=0, shape=(37, 53)):
    grid = np.random.default_rng(seed).random(shape) < 0.3
    return OccupancyMap(grid, resolution=0.07, origin_x=-1.3, origin_y=2.9)


def test_maps_survive_a_restart(tmp_path):
    store = MapStore(tmp_path)
    occ = _map()
    info = store.put(occ)
    assert info.map_id == occ.content_id() and (info.width, info.height) == (53, 37)
    assert store.put(_map()).map_id == info.map_id and len(store) == 1  # same content, same id
    again = MapStore(tmp_path)  # a new process on the same data dir
    assert again.info(info.map_id) == info
    loaded = again.get(info.map_id)
    assert np.array_equal(loaded.grid, occ.grid)
    assert (loaded.resolution, loaded.origin_x, loaded.origin_y) == (0.07, -1.3, 2.9)
    assert not list((tmp_path / "maps").glob("*.tmp"))


def test_torn_and_altered_files_are_ignored_after_restart(tmp_path):
    store = MapStore(tmp_path)
    torn, altered, good = (store.put(_map(seed)).map_id for seed in (1, 2, 3))
    path = tmp_path / "maps" / f"{torn}{SUFFIX}"
    path.write_bytes(path.read_bytes()[:-100])  # a crash mid-write
    path = tmp_path / "maps" / f"{altered}{SUFFIX}"
    blob = bytearray(path.read_bytes())
    blob[-5] ^= 0x01
    path.write_bytes(bytes(blob))
    restarted = MapStore(tmp_path)
    assert restarted.get(good) is not None
    for map_id in (torn, altered):
        with pytest.raises(NotFoundError):
            restarted.get(map_id)
    assert set(restarted.ignored) == {f"{torn}{SUFFIX}", f"{altered}{SUFFIX}"}
    assert "checksum mismatch" in restarted.ignored[f"{torn}{SUFFIX}"]
    restarted.put(_map(1))  # posting the map again repairs it
    assert MapStore(tmp_path).get(torn) is not None


def test_delete_and_memory_bound(tmp_path):
    store = MapStore(tmp_path, memory_bytes=37 * 53)  # room for one decoded map
    a, b = store.put(_map(4)).map_id, store.put(_map(5)).map_id
    assert np.array_equal(store.get(a).grid, _map(4).grid)  # read back from disk after eviction
    assert store.stats()["memory"]["entries"] == 1
    store.delete(a)
    with pytest.raises(NotFoundError):
        store.get(a)
    with pytest.raises(NotFoundError):
        store.delete(a)
    assert [p.name for p in (tmp_path / "maps").iterdir()] == [f"{b}{SUFFIX}"]
