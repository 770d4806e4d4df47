"""Posted maps on disk: atomic writes, a checksum per file, content-hash ids.

A map file is MAGIC + sha256(body) + body (an .npz of the packed grid and the metric
frame), written to a temporary file, fsynced and renamed into place. On start every file
is verified; a torn or altered one is logged and ignored, never served. Decoded maps are
kept in memory in a byte-bounded LRU; the rest are read back on demand.
"""

import errno
import hashlib
import io
import logging
import os
import re
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from diffnav_server.engine.errors import NotFoundError, StorageFullError
from diffnav_server.engine.map_cache import ByteLRU
from diffnav_server.engine.types import MapInfo, Pose

from diffnav.maps import OccupancyMap

log = logging.getLogger(__name__)

MAGIC = b"DNMAP001"
MAP_ID = re.compile(r"[0-9a-f]{64}")  # a content id (sha256 hex): the only names looked up on disk
SUFFIX = ".map"


def map_info(map_id: str, occ: OccupancyMap) -> MapInfo:
    height, width = occ.grid.shape
    return MapInfo(
        map_id, width, height, float(occ.resolution), Pose(float(occ.origin_x), float(occ.origin_y))
    )


def encode_map(occ: OccupancyMap) -> bytes:
    buf = io.BytesIO()
    grid = np.asarray(occ.grid, dtype=bool)
    np.savez(
        buf,
        shape=np.array(grid.shape, dtype=np.int64),
        bits=np.packbits(grid, axis=None),
        frame=np.array([occ.resolution, occ.origin_x, occ.origin_y], dtype=np.float64),
    )
    body = buf.getvalue()
    return MAGIC + hashlib.sha256(body).digest() + body


def decode_map(blob: bytes) -> OccupancyMap:
    """The map in a file's bytes; ValueError when the file is torn or altered."""
    head = len(MAGIC) + 32
    if len(blob) < head or blob[: len(MAGIC)] != MAGIC:
        raise ValueError("not a map file (bad header)")
    body = blob[head:]
    if hashlib.sha256(body).digest() != blob[len(MAGIC) : head]:
        raise ValueError("checksum mismatch (torn or altered file)")
    with np.load(io.BytesIO(body)) as z:
        shape = tuple(int(v) for v in z["shape"])
        grid = np.unpackbits(z["bits"], count=shape[0] * shape[1]).astype(bool).reshape(shape)
        resolution, origin_x, origin_y = (float(v) for v in z["frame"])
    return OccupancyMap(grid, resolution=resolution, origin_x=origin_x, origin_y=origin_y)


@contextmanager
def full_disk_refused():
    """A full data directory (or quota) refuses the map with a 507 instead of failing the request."""
    try:
        yield
    except OSError as e:
        if e.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        raise StorageFullError(f"the data directory has no room for this map: {e.strerror}") from None


class MapStore:
    def __init__(self, data_dir: Path, memory_bytes: int = 256 << 20):
        self.dir = Path(data_dir) / "maps"
        self._dir = str(self.dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.ignored: dict[str, str] = {}  # file name -> why it is not served
        self._info: dict[str, MapInfo] = {}
        self._maps = ByteLRU(memory_bytes, sizeof=lambda m: m.grid.size)  # decoded grids, one byte per cell
        self._lock = threading.Lock()
        for path in self.dir.glob(".*.tmp"):  # a write a crash cut short (never renamed: never a map)
            path.unlink(missing_ok=True)
        for path in sorted(self.dir.glob(f"*{SUFFIX}")):
            self._index(path)

    def _index(self, path: Path) -> None:
        map_id = path.name[: -len(SUFFIX)]
        try:
            occ = decode_map(path.read_bytes())
            if occ.content_id() != map_id:
                raise ValueError(f"content id {occ.content_id()} does not match the file name")
        except (OSError, ValueError, KeyError) as e:
            self.ignored[path.name] = str(e)
            log.error("ignoring stored map %s: %s", path, e)
            return
        self._info[map_id] = map_info(map_id, occ)
        self._maps.put(map_id, occ)

    def put(self, occ: OccupancyMap) -> MapInfo:
        """Persist the map (a no-op when the same content is stored) and return its metadata."""
        map_id = occ.content_id()
        with self._lock, full_disk_refused():
            if map_id in self._info and (self.dir / f"{map_id}{SUFFIX}").exists():  # not deleted elsewhere
                return self._info[map_id]
            fd, tmp = tempfile.mkstemp(prefix=f".{map_id}.", suffix=".tmp", dir=self.dir)
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(encode_map(occ))
                    f.flush()
                    os.fsync(f.fileno())
                os.replace(tmp, self.dir / f"{map_id}{SUFFIX}")
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
            dir_fd = os.open(self.dir, os.O_RDONLY)
            try:
                os.fsync(dir_fd)  # the rename itself survives a crash
            finally:
                os.close(dir_fd)
            self._info[map_id] = info = map_info(map_id, occ)
        self._maps.put(map_id, occ)
        return info

    def info(self, map_id: str) -> MapInfo:
        """The map's metadata. Several processes may share the data directory (engine replicas,
        diffnav_server.cluster): a map another one stored is indexed on first sight, and one it
        deleted (its file gone) is forgotten here too."""
        with self._lock:
            info = self._info.get(map_id)
        path = f"{self._dir}/{map_id}{SUFFIX}"  # per replan: str + os.path, 1/3 of pathlib
        if info is None and MAP_ID.fullmatch(map_id) and os.path.exists(path):
            self._index(Path(path))
            with self._lock:
                info = self._info.get(map_id)
        elif info is not None and not os.path.exists(path):
            with self._lock:
                self._info.pop(map_id, None)
            self._maps.discard(lambda k: k == map_id)
            info = None
        if info is None:
            raise NotFoundError(f"unknown map {map_id!r}")
        return info

    def get(self, map_id: str) -> OccupancyMap:
        self.info(map_id)
        occ = self._maps.get(map_id)
        if occ is None:
            try:
                occ = decode_map((self.dir / f"{map_id}{SUFFIX}").read_bytes())
            except (OSError, ValueError) as e:
                log.error("stored map %s became unreadable: %s", map_id, e)
                raise NotFoundError(f"map {map_id!r} is no longer readable") from e
            self._maps.put(map_id, occ)
        return occ

    def delete(self, map_id: str) -> None:
        """Remove the map; a 404 when it is unknown here or its file is gone (another process of
        the same data directory deleted it)."""
        self.info(map_id)
        with self._lock:
            known = self._info.pop(map_id, None) is not None
            try:
                (self.dir / f"{map_id}{SUFFIX}").unlink()
            except FileNotFoundError:
                known = False
        self._maps.discard(lambda k: k == map_id)
        if not known:
            raise NotFoundError(f"unknown map {map_id!r}")

    def __len__(self) -> int:
        with self._lock:
            return len(self._info)

    def stats(self) -> dict:
        return {"stored": len(self), "ignored": len(self.ignored), "memory": self._maps.stats()}
