"""Two map stores on one data directory, as engine replicas share it (no Ray needed): a map
stored by one is served by the other, a delete by one is a 404 on both, and storing it again
where it was known still writes it."""

import numpy as np
import pytest
from diffnav_server.engine.errors import NotFoundError
from diffnav_server.engine.map_store import MapStore

from diffnav.maps import OccupancyMap


def test_replicas_share_maps_through_the_data_dir(tmp_path):
    a, b = MapStore(tmp_path), MapStore(tmp_path)
    occ = OccupancyMap(np.eye(16, dtype=bool), resolution=0.05, origin_x=0.0, origin_y=0.0)
    map_id = a.put(occ).map_id
    assert b.info(map_id) == a.info(map_id)  # found on disk on first sight
    np.testing.assert_array_equal(b.get(map_id).grid, occ.grid)
    a.delete(map_id)
    for store in (a, b):
        with pytest.raises(NotFoundError):
            store.info(map_id)
    with pytest.raises(NotFoundError):
        b.delete(map_id)  # gone already: a 404, not a 204
    b.put(occ)  # b knew it: it must write it again, not trust its memory
    assert MapStore(tmp_path).info(map_id).map_id == map_id
    with pytest.raises(NotFoundError):
        a.info("../../etc/passwd")  # only content ids are looked up on disk
