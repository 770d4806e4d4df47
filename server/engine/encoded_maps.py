"""The engine's models and maps: which loaded model a request gets, its map (stored or inline,
checked against the limits), and the map as that model sees it (`EncodedMap`, cached per
(model, map)).

A part of `Engine` (diffnav_server.engine.engine) kept apart from the requests that use it;
the engine sets the registry, store, limits, cache and answers it reads.
"""

from dataclasses import dataclass

import numpy as np
from diffnav_server.engine.errors import InvalidError, OverloadedError, TooLargeError
from diffnav_server.engine.inputs import model_scan
from diffnav_server.engine.types import MapInfo, ModelInfo, Scan
from diffnav_server.registry import LoadedModel

from diffnav.maps import MapFrame, OccupancyMap, resample_to_raster


@dataclass
class EncodedMap:
    """What a (model, map) pair needs at sampling time; one cache entry."""

    key: tuple  # (model ref, encoder checksum, map id)
    frame: MapFrame  # metric <-> normalized
    raster: np.ndarray  # (S, S) bool, the model's view of the map
    features: dict[str, np.ndarray]  # loc_features (1, Cl, Hl, Wl) [, plan_features (1, Cp, Hp, Wp)]

    @property
    def nbytes(self) -> int:
        return self.raster.nbytes + sum(f.nbytes for f in self.features.values())


class ModelsAndMaps:
    """Models and maps of `Engine`: resolving both for a request, and the encoding cache."""

    @property
    def ready(self) -> bool:
        return len(self.registry) > 0

    def models(self) -> list[ModelInfo]:
        return self.registry.models()

    def _model(self, ref: str | None, prefer: str | None = None) -> LoadedModel:
        if not self.ready:
            raise OverloadedError("no model is loaded", retry_after=1.0, http_status=503)
        return self.registry.get(ref, kind=prefer)

    def _joint(self, model: str | None) -> LoadedModel:
        m = self._model(model)
        if m.kind != "joint":
            raise InvalidError(f"model {m.ref} is a {m.kind} model and cannot plan")
        return m

    def _check_map(self, occ) -> None:
        if not isinstance(occ, OccupancyMap):
            raise InvalidError(f"a map must be an OccupancyMap, got {type(occ).__name__}")
        side = max(occ.grid.shape)
        if side > self.limits.max_map_side:
            raise TooLargeError(f"map has {side} cells a side, at most {self.limits.max_map_side}")

    def put_map(self, occ: OccupancyMap) -> MapInfo:
        self._check_map(occ)
        return self.store.put(occ)

    def get_map(self, map_id: str) -> MapInfo:
        return self.store.info(map_id)

    def delete_map(self, map_id: str) -> None:
        self.store.delete(map_id)
        self.cache.discard(lambda key: key[2] == map_id)
        self.answers.discard(map_id)

    def _resolve_map(self, map_ref) -> tuple[str, OccupancyMap]:
        if isinstance(map_ref, str):
            return map_ref, self.store.get(map_ref)
        self._check_map(map_ref)
        return map_ref.content_id(), map_ref

    def _encoded(self, model: LoadedModel, map_id: str, occ: OccupancyMap) -> EncodedMap:
        key = (model.ref, model.manifest.files.get(model.manifest.graphs["encoder"].onnx), map_id)

        def encode() -> EncodedMap:
            raster, frame = resample_to_raster(occ, model.manifest.map_size)  # (S, S) bool
            occupancy = raster.astype(np.float32)[None, None]  # (1, 1, S, S)
            outputs = model.encoder.run({"occupancy": occupancy})
            features = dict(zip(model.encoder.output_names, outputs, strict=True))
            return EncodedMap(key, frame, raster, features)

        return self.cache.get_or_compute(key, encode)

    def _prepare(self, m: LoadedModel, map_ref, scan: Scan):
        """(map id, map, encoded map, model scan): the scan is checked before the map is encoded."""
        map_id, occ = self._resolve_map(map_ref)
        scan_n = model_scan(scan, MapFrame.of(occ), m.manifest.num_rays)
        return map_id, occ, self._encoded(m, map_id, occ), scan_n
