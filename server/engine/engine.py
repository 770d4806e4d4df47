"""The inference engine: localize, plan and warm-started replanning on exported models.

All inputs and outputs are metric, in the map frame; `diffnav.maps.MapFrame` converts to
and from the models' normalized frame. Encoded maps are cached per (model, map), the
numpy sampler of diffnav.diffusion drives the ONNX (or TorchScript) denoiser through the
dynamic batcher, and answers are chosen among the usable samples (no collision with the
raster, no jump) by KDE or the scan rule (diffnav.diffusion.selection).
"""

import functools
import math
import threading
import time
from contextlib import nullcontext
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from diffnav_server.engine.batcher import DenoiseBatcher, DenoiseCall, stack_calls
from diffnav_server.engine.errors import InvalidError, OverloadedError, TooLargeError
from diffnav_server.engine.groups import GroupRunner
from diffnav_server.engine.map_cache import ByteLRU
from diffnav_server.engine.map_store import MapStore
from diffnav_server.engine.sessions import Session, SessionStore
from diffnav_server.engine.types import (
    LocalizeResult,
    MapInfo,
    ModelInfo,
    Odometry,
    PlanResult,
    Pose,
    ReplanResult,
    Scan,
)
from diffnav_server.registry import LoadedModel, Registry

from diffnav.constants import NO_HIT_RANGE
from diffnav.diffusion import (
    SELECTIONS,
    EDMSchedule,
    kde_select,
    path_collides_raster,
    sample,
    scan_select,
    shortest_agreeing,
    sigma_steps,
    usable_paths,
    warm_start,
)
from diffnav.maps import MapFrame, OccupancyMap, resample_to_raster
from diffnav.scan_model import ScanModel, ScanPoints
from diffnav.se2 import compose, wrap_angle


@dataclass(frozen=True)
class EngineLimits:
    max_samples: int = 1024  # samples per localize/plan (InvalidError beyond)
    max_steps: int = 100  # denoising steps per request (InvalidError beyond)
    max_map_side: int = 4096  # cells per map side (TooLargeError beyond)
    cache_bytes: int = 256 << 20  # encoded-map cache (features + raster), LRU beyond
    scan_model_bytes: int = 128 << 20  # measurement models of "scan" selection (one per raster), LRU beyond
    map_memory_bytes: int = 256 << 20  # decoded stored maps kept in memory, LRU beyond
    max_sessions: int = 256  # open replanning sessions (OverloadedError beyond)
    session_idle_s: float = 300.0  # a session expires after this long without a call
    batching: bool = True  # stack concurrent denoiser calls, group concurrent replans (False: one call each)
    max_batch: int = 1024  # most samples in one stacked denoiser call
    batch_delay_ms: float = 2.0  # longest a denoiser call waits for others to join it
    max_queue: int = 256  # denoiser calls (and replans) waiting at most (OverloadedError beyond)
    replan_workers: int = 2  # replan groups running at once: one in its graph call, one in numpy
    # A warm-started replan falls back to a full plan when its start lands farther than this
    # (normalized units; 0.1 = 5% of the map side, ~3 pixels) from the odometry prediction.
    jump_threshold: float = 0.1
    backend: str = "onnx"  # "onnx" | "torchscript"
    threads: int | None = None  # intra-op threads per graph (None: backends.default_threads())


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


def _finite(name: str, values) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidError(f"{name} must be numbers, got {values!r}") from None
    if not np.isfinite(a).all():
        raise InvalidError(f"{name} must be finite")
    return a


def _collides_metric(occ: OccupancyMap, paths: np.ndarray) -> np.ndarray:
    """Whether each metric path (B, N, 3), interpolated, touches an obstacle cell of the map.  # (B,)"""
    height, width = occ.grid.shape
    size = np.array([width, height]) * occ.resolution
    origin = np.array([occ.origin_x, occ.origin_y])
    uv = (paths[..., :2] - origin) / size * 2.0 - 1.0  # each axis to [-1, 1]: one cell = 2 / side
    return path_collides_raster(np.concatenate([uv, paths[..., 2:]], axis=-1), occ.grid)


@functools.lru_cache(maxsize=256)
def _nearest_rays(n: int, angle_min: float, increment: float, num_rays: int) -> np.ndarray:
    """The scan ray nearest (on the circle) to each model ray: a robot's scans keep one
    geometry, so replans look it up instead of comparing all n x R angles again.  # (R,)"""
    angles = angle_min + increment * np.arange(n)  # (n,)
    targets = 2.0 * math.pi * np.arange(num_rays) / num_rays  # (R,)
    nearest = np.abs(wrap_angle(targets[:, None] - angles[None, :])).argmin(axis=1)  # (R,)
    nearest.flags.writeable = False  # shared between calls
    return nearest


class RowRngs:
    """Stacked rows' own generators behind one `standard_normal`: each row draws its noise from
    its session's rng, so a replan does not depend on which replans share its group."""

    def __init__(self, rngs: list[np.random.Generator]):
        self.rngs = rngs

    def standard_normal(self, shape) -> np.ndarray:
        if shape[0] != len(self.rngs):
            raise ValueError(f"{len(self.rngs)} generators cannot draw {shape[0]} rows")
        return np.stack([rng.standard_normal(shape[1:]) for rng in self.rngs])  # (B, ...)


@dataclass
class WarmStart:
    """One replan's inputs to a grouped warm start (normalized frame)."""

    model: LoadedModel
    occ: OccupancyMap  # the map itself, for the metric collision check
    enc: EncodedMap
    scan_n: np.ndarray  # (R,) model scan
    goal_n: np.ndarray  # (3,)
    previous: np.ndarray  # (N, 3) the session's last path
    motion: np.ndarray  # (3,) odometry since then, in the normalized frame (zero: none reported)
    rng: np.random.Generator  # the session's (its replans' noise stream)


@dataclass
class Warmed:
    """A warm start's outcome: its path, and whether it passed the checks (else: a full plan)."""

    path: np.ndarray  # (N, 3) float32, normalized
    ok: bool  # usable, and its start within jump_threshold of the prediction
    poses: list[Pose]  # the path in metric poses
    collision_free: bool  # against the map itself


def reanchor(paths: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Move each path's first pose to its start, fading the shift out linearly to none at the goal.

    # paths (..., N, 3), starts (..., 3) -> (..., N, 3)
    """
    shift = starts - paths[..., 0, :]  # (..., 3)
    shift[..., 2] = wrap_angle(shift[..., 2])
    fade = np.linspace(1.0, 0.0, paths.shape[-2])[:, None]  # (N, 1)
    warm = paths + fade * shift[..., None, :]
    warm[..., 2] = wrap_angle(warm[..., 2])
    return warm


class Engine:
    def __init__(self, registry: Registry, store: MapStore, limits: EngineLimits = EngineLimits()):
        self.registry = registry
        self.store = store
        self.limits = limits
        self.cache = ByteLRU(limits.cache_bytes, sizeof=lambda e: e.nbytes)
        self.scan_models = ByteLRU(limits.scan_model_bytes, sizeof=lambda e: e.nbytes)
        self.sessions = SessionStore(limits.max_sessions, limits.session_idle_s)
        self.batcher = (
            DenoiseBatcher(limits.max_batch, limits.batch_delay_ms / 1000.0, limits.max_queue)
            if limits.batching
            else None
        )
        # Concurrent replans run as groups (one vectorized warm start), unless batching is off.
        self.replans = (
            GroupRunner(self._warm_starts, limits.max_batch, limits.max_queue, limits.replan_workers)
            if limits.batching
            else None
        )
        self._counts = dict.fromkeys(("localize", "plan", "replan", "replan_fallbacks", "direct_calls"), 0)
        self._lock = threading.Lock()

    @classmethod
    def from_dirs(cls, models_dir: Path | None, data_dir: Path, **limits) -> "Engine":
        """Load every bundle under models_dir (None: the bundled models/) and the maps in data_dir."""
        known = {f.name for f in fields(EngineLimits)}
        unknown = set(limits) - known
        if unknown:
            raise TypeError(f"unknown engine limits {sorted(unknown)}")
        lim = EngineLimits(**limits)
        registry = Registry(models_dir, backend=lim.backend, threads=lim.threads)
        registry.rescan()
        return cls(registry, MapStore(data_dir, lim.map_memory_bytes), lim)

    # --- models and maps -------------------------------------------------------------

    @property
    def ready(self) -> bool:
        return len(self.registry) > 0

    def models(self) -> list[ModelInfo]:
        return self.registry.models()

    def _model(self, ref: str | None, prefer: str | None = None) -> LoadedModel:
        if not self.ready:
            raise OverloadedError("no model is loaded", retry_after=1.0, http_status=503)
        return self.registry.get(ref, kind=prefer)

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
        self.scan_models.discard(lambda key: key[0] == map_id)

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
        scan_n = self._model_scan(scan, MapFrame.of(occ), m.manifest.num_rays)
        return map_id, occ, self._encoded(m, map_id, occ), scan_n

    # --- inputs in the model frame ---------------------------------------------------

    def _rng(self, seed) -> np.random.Generator:
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0
        ):
            raise InvalidError(f"seed must be a non-negative integer or null, got {seed!r}")
        return np.random.default_rng(seed)

    def _check_work(self, num_samples, steps) -> None:
        for name, value, most in (
            ("num_samples", num_samples, self.limits.max_samples),
            ("steps", steps, self.limits.max_steps),
        ):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 1 <= value <= most:
                raise InvalidError(f"{name} must be an integer in [1, {most}], got {value!r}")

    def _model_scan(self, scan: Scan, frame: MapFrame, num_rays: int) -> np.ndarray:
        """A LaserScan -> the model's `num_rays` normalized ranges (no hit = NO_HIT_RANGE).  # (R,)"""
        if not isinstance(scan, Scan):
            raise InvalidError(f"scan must be a Scan, got {type(scan).__name__}")
        try:
            raw = scan.ranges  # an array already (NaN for null) from the API layers: no per-ray Python loop
            ranges = np.asarray(
                raw if isinstance(raw, np.ndarray) else [math.nan if r is None else r for r in raw],
                dtype=np.float64,
            )
            n = len(ranges)
            increment = (
                2.0 * math.pi / max(n, 1) if scan.angle_increment is None else float(scan.angle_increment)
            )
            angle_min, range_max = float(scan.angle_min), float(scan.range_max)
        except (TypeError, ValueError) as e:
            raise InvalidError(f"malformed scan: {e}") from None
        if ranges.ndim != 1 or n == 0:
            raise InvalidError(f"scan ranges must be a non-empty list of numbers, got shape {ranges.shape}")
        if np.isinf(ranges).any() or (ranges < 0).any():
            raise InvalidError("scan ranges must be finite and >= 0 (null/NaN for no hit)")
        if not (math.isfinite(angle_min) and math.isfinite(increment) and increment != 0.0):
            raise InvalidError("scan angle_min and angle_increment must be finite, the increment nonzero")
        if math.isnan(range_max) or range_max <= 0.0:
            raise InvalidError("scan range_max must be > 0")
        if n * abs(increment) < 2.0 * math.pi * (1.0 - 1e-6):
            raise InvalidError(
                f"the scan covers {math.degrees(n * abs(increment)):.1f} degrees; this model needs "
                "rays over the full circle"
            )
        hit = np.isfinite(ranges) & (ranges < range_max)
        # A range past NO_HIT_RANGE ends outside the map, where nothing is hit: the same as no hit
        # (and no huge range overflows the float32 model input).
        with np.errstate(over="ignore"):
            normalized = np.where(
                hit, np.minimum(frame.range_to_norm(np.where(hit, ranges, 0.0)), NO_HIT_RANGE), NO_HIT_RANGE
            )
        return normalized[_nearest_rays(n, angle_min, increment, num_rays)].astype(np.float32)

    def _cond(self, model: LoadedModel, scan_n: np.ndarray, goal_n: np.ndarray | None, batch: int) -> dict:
        """The per-row conditioning of `batch` samples of one request.  # scan (B, R), goal (B, 3)"""
        cond = {"scan": np.repeat(scan_n[None], batch, axis=0), "map_index": np.zeros(batch, dtype=np.int64)}
        if model.kind == "joint":
            goal = np.zeros(3) if goal_n is None else goal_n
            cond["goal"] = np.repeat(goal.astype(np.float32)[None], batch, axis=0)
        return cond

    def _denoiser(self, model: LoadedModel, features: dict, features_key, batched: bool = True):
        """The sampler's `denoise(x, sigma, cond)` for this model and these encoded maps (cond's
        map_index rows into them), through the batcher unless `batched` is False (or it is off)."""

        def denoise(x, sigma, cond):
            feeds = {"x": x.astype(np.float32), "sigma": sigma.astype(np.float32), **cond}
            if batched and self.batcher is not None:
                return self.batcher.run(model, feeds, features, features_key)
            with self._lock:
                self._counts["direct_calls"] += 1
            return model.denoiser.run(feeds | features)[0]

        return denoise

    def _sampling(self):
        return self.batcher.caller() if self.batcher is not None else nullcontext()

    @staticmethod
    def _schedule(model: LoadedModel) -> EDMSchedule:
        return model.manifest.schedule.edm()

    def _sample(self, model, enc, cond, num_samples, steps, rng) -> np.ndarray:
        """Samples from noise.  # (B, N, 3) normalized"""
        sigmas = sigma_steps(steps, self._schedule(model))
        shape = (num_samples, model.manifest.horizon, 3)
        with self._sampling():
            sampler = model.manifest.sampler
            x = sample(
                self._denoiser(model, enc.features, enc.key),
                cond,
                shape,
                sigmas,
                rng,
                sampler.solver_for(steps),
            )
        if not np.isfinite(x).all(axis=(1, 2)).any():
            raise InvalidError("the model gave no finite sample: the request's values are out of its range")
        return x

    def _count(self, key: str) -> None:
        with self._lock:
            self._counts[key] += 1

    @staticmethod
    def _check_selection(selection) -> None:
        if selection not in SELECTIONS:
            raise InvalidError(f"selection must be one of {list(SELECTIONS)}, got {selection!r}")

    def _select(self, enc: EncodedMap, starts: np.ndarray, valid: np.ndarray, scan_n, selection: str):
        """Index of the chosen sample and every sample's KDE density.  # (B, 3), (B,) -> int, (B,)

        "kde" is the paper's rule; "scan" takes the valid sample whose start pose the scan fits
        best under the raster's measurement model (diffnav.scan_model), built once per raster.
        """
        index, density = kde_select(starts, valid)
        if selection == "scan":
            key = (enc.key[2], enc.raster.shape)
            model = self.scan_models.get_or_compute(key, lambda: ScanModel(enc.raster))
            points = ScanPoints.from_scan(np.where(scan_n >= NO_HIT_RANGE, np.inf, scan_n))
            index = scan_select(model.cost(starts, points), valid)
        return index, density

    # --- localize / plan / replan ---------------------------------------------------

    def localize(
        self,
        map_ref,
        scan: Scan,
        num_samples: int = 64,
        steps: int = 10,
        seed: int | None = None,
        model: str | None = None,
        return_samples: bool = False,
        selection: str = "kde",
    ) -> LocalizeResult:
        """Global localization; with no model named, the default localizer if one is loaded."""
        t0 = time.perf_counter()
        self._check_work(num_samples, steps)
        self._check_selection(selection)
        rng = self._rng(seed)
        m = self._model(model, prefer="localizer")
        _, _, enc, scan_n = self._prepare(m, map_ref, scan)
        t1 = time.perf_counter()
        x = self._sample(m, enc, self._cond(m, scan_n, None, num_samples), num_samples, steps, rng)
        t2 = time.perf_counter()
        starts = x[:, 0]  # (B, 3)
        valid = ~path_collides_raster(x[:, :1], enc.raster)
        index, density = self._select(enc, starts, valid, scan_n, selection)
        metric = enc.frame.to_metric(starts.astype(np.float64))  # (B, 3)
        samples = None
        if return_samples:  # non-finite samples (possible for extreme inputs) cannot be sent
            samples = [
                (Pose.from_array(p), float(d))
                for p, d in zip(metric, density, strict=True)
                if np.isfinite(p).all()
            ]
        self._count("localize")
        t3 = time.perf_counter()
        return LocalizeResult(Pose.from_array(metric[index]), samples, m.ref, _timing(t0, t1, t2, t3))

    def _joint(self, model: str | None) -> LoadedModel:
        m = self._model(model)
        if m.kind != "joint":
            raise InvalidError(f"model {m.ref} is a {m.kind} model and cannot plan")
        return m

    def _plan_normalized(
        self, m, enc, scan_n, goal_n, num_samples, steps, rng, selection
    ) -> tuple[np.ndarray, int]:
        """Candidate paths (B, N, 3) and the chosen one's index: usable paths only, the rule picks
        the start, the shortest path from that start wins."""
        paths = self._sample(m, enc, self._cond(m, scan_n, goal_n, num_samples), num_samples, steps, rng)
        valid = usable_paths(paths, enc.raster)
        index, _ = self._select(enc, paths[:, 0], valid, scan_n, selection)
        return paths, shortest_agreeing(paths, valid, index)

    def _plan_result(self, m, occ, enc, paths, index, return_candidates) -> PlanResult:
        path = enc.frame.to_metric(paths[index].astype(np.float64))  # (N, 3)
        candidates = None
        if return_candidates:
            candidates = [
                [Pose.from_array(p) for p in enc.frame.to_metric(c.astype(np.float64))]
                for c in paths
                if np.isfinite(c).all()
            ]
        poses = [Pose(*p) for p in path.tolist()]  # (N, 3) -> N Poses, without a float() per number
        return PlanResult(poses, poses[0], not _collides_metric(occ, path[None])[0], candidates, m.ref)

    def plan(
        self,
        map_ref,
        scan: Scan,
        goal: Pose,
        num_samples: int = 64,
        steps: int = 5,
        seed: int | None = None,
        model: str | None = None,
        return_candidates: bool = False,
        selection: str = "kde",
    ) -> PlanResult:
        result, _ = self._plan(
            map_ref, scan, goal, num_samples, steps, seed, model, return_candidates, selection
        )
        return result

    def _plan(self, map_ref, scan, goal, num_samples, steps, seed, model, return_candidates, selection):
        t0 = time.perf_counter()
        self._check_work(num_samples, steps)
        self._check_selection(selection)
        rng = self._rng(seed)
        m = self._joint(model)
        goal_m = _finite("goal", Pose.to_array(goal) if isinstance(goal, Pose) else goal)
        if goal_m.shape != (3,):
            raise InvalidError("goal must be a pose (x, y, theta)")
        goal_m = np.array([goal_m[0], goal_m[1], wrap_angle(goal_m[2])])  # models know wrapped headings
        map_id, occ, enc, scan_n = self._prepare(m, map_ref, scan)
        goal_n = enc.frame.to_norm(goal_m)
        t1 = time.perf_counter()
        paths, index = self._plan_normalized(m, enc, scan_n, goal_n, num_samples, steps, rng, selection)
        t2 = time.perf_counter()
        result = self._plan_result(m, occ, enc, paths, index, return_candidates)
        self._count("plan")
        result.timing_ms = _timing(t0, t1, t2, time.perf_counter())
        return result, (m, map_id, occ, goal_m, paths[index])

    def open_session(
        self,
        map_ref,
        scan: Scan,
        goal: Pose,
        num_samples: int = 64,
        steps: int = 5,
        seed: int | None = None,
        model: str | None = None,
        return_candidates: bool = False,
        selection: str = "kde",
    ) -> tuple[str, PlanResult]:
        """Plan from scratch and keep the path for warm-started replans."""
        result, (m, map_id, occ, goal_m, path_n) = self._plan(
            map_ref, scan, goal, num_samples, steps, seed, model, return_candidates, selection
        )
        session = Session(
            model_ref=m.ref,
            map_id=map_id,
            map_ref=map_ref if isinstance(map_ref, str) else occ,
            goal=goal_m,
            path=path_n,
            plan_kwargs={"num_samples": num_samples, "steps": steps, "seed": seed, "selection": selection},
            rng=np.random.default_rng(None if seed is None else [seed, 1]),
        )
        self.sessions.add(session)
        return session.id, result

    def replan(self, session_id: str, scan: Scan, odometry: Odometry | None = None) -> ReplanResult:
        """Warm start: the last path re-anchored on the odometry-predicted start, noised to the
        model's replan sigma and denoised in its replan steps (1 by default), in a group with the
        replans of other sessions running at the same time. Falls back to a full plan when the
        denoised path collides or jumps between poses, or its start lands more than
        `jump_threshold` from the prediction."""
        t0 = time.perf_counter()
        session = self.sessions.get(session_id)
        with session.lock:
            m = self.registry.get(session.model_ref)
            _, occ, enc, scan_n = self._prepare(m, session.map_ref, scan)
            motion = np.zeros(3)
            if odometry is not None:
                odo = _finite(
                    "odometry", Odometry.to_array(odometry) if isinstance(odometry, Odometry) else odometry
                )
                if odo.shape != (3,):
                    raise InvalidError("odometry must be (dx, dy, dtheta)")
                motion = np.array([*enc.frame.range_to_norm(odo[:2]), odo[2]])
            goal_n = enc.frame.to_norm(session.goal)
            request = WarmStart(m, occ, enc, scan_n, goal_n, session.path, motion, session.rng)
            t1 = time.perf_counter()
            warmed = (
                self.replans.run(request) if self.replans is not None else self._warm_starts([request])[0]
            )
            path, poses, collision_free = warmed.path, warmed.poses, warmed.collision_free
            if not warmed.ok:
                self._count("replan_fallbacks")
                kw = session.plan_kwargs
                paths, index = self._plan_normalized(
                    m, enc, scan_n, goal_n, kw["num_samples"], kw["steps"], session.rng, kw["selection"]
                )
                path = paths[index]
            t2 = time.perf_counter()
            session.path = np.asarray(path, dtype=np.float32)
            session.seq += 1
            if not warmed.ok:
                result = self._plan_result(m, occ, enc, session.path[None], 0, False)
                poses, collision_free = result.path, result.collision_free
            self._count("replan")
            timing = _timing(t0, t1, t2, time.perf_counter())
            return ReplanResult(poses, poses[0], collision_free, session.seq, timing, warmed.ok)

    def _warm_starts(self, requests: list[WarmStart]) -> list[Warmed]:
        """Warm starts of several sessions: one graph call per model (its maps' features stacked),
        and the checks and metric conversions once per map. The call goes to the graph itself, not
        through the batcher: a group is a stack already, and beside the batcher's calls it runs on
        the other core."""
        out: list[Warmed | None] = [None] * len(requests)
        by_model: dict[str, list[int]] = {}
        for i, r in enumerate(requests):
            by_model.setdefault(r.model.ref, []).append(i)
        for rows in by_model.values():
            group = [requests[i] for i in rows]
            m, sampler = group[0].model, group[0].model.manifest.sampler
            # The batcher's stacking: each map's features once, map_index (G,) into them.
            cond, _ = stack_calls(
                [
                    DenoiseCall(m, self._cond(m, r.scan_n, r.goal_n, 1), r.enc.features, r.enc.key, 1)
                    for r in group
                ]
            )
            features = {name: cond.pop(name) for name in group[0].enc.features}
            previous = np.stack([r.previous for r in group]).astype(np.float64)  # (G, N, 3)
            predicted = compose(previous[:, 0], np.stack([r.motion for r in group]))  # (G, 3)
            paths = warm_start(
                self._denoiser(m, features, None, batched=False),
                cond,
                reanchor(previous, predicted),  # (G, N, 3)
                sampler.replan_sigma,
                sampler.replan_steps,
                self._schedule(m),
                RowRngs([r.rng for r in group]),
                sampler.solver_for(sampler.replan_steps),
            )
            # The re-anchored paths may touch an obstacle: the denoising step is what pulls them
            # clear, so only its output is checked.
            close = np.hypot(*(paths[:, 0, :2] - predicted[:, :2]).T) <= self.limits.jump_threshold  # (G,)
            by_map: dict[tuple, list[int]] = {}  # encoded map -> its positions in the group
            for j, r in enumerate(group):
                by_map.setdefault(r.enc.key, []).append(j)
            for js in by_map.values():
                enc, occ = group[js[0]].enc, group[js[0]].occ
                usable = usable_paths(paths[js], enc.raster)  # (k,)
                metric = enc.frame.to_metric(paths[js].astype(np.float64))  # (k, N, 3)
                free = ~_collides_metric(occ, metric)  # (k,)
                for n, j in enumerate(js):
                    poses = [Pose(*p) for p in metric[n].tolist()]
                    out[rows[j]] = Warmed(paths[j], bool(close[j] and usable[n]), poses, bool(free[n]))
        return out

    def close_session(self, session_id: str) -> None:
        self.sessions.close(session_id)

    # --- operations -------------------------------------------------------------------

    def stats(self) -> dict:
        with self._lock:
            counts = dict(self._counts)
        denoiser = self.batcher.stats() if self.batcher is not None else {}
        replans = self.replans.stats() if self.replans is not None else {}
        return {
            "requests": counts,
            "map_cache": self.cache.stats(),
            "scan_model_cache": self.scan_models.stats(),
            "maps": self.store.stats(),
            "denoiser": denoiser,
            "replan_groups": replans,
            "sessions": {
                "open": len(self.sessions),
                "expired": self.sessions.expired,
                "max": self.limits.max_sessions,
            },
            "models": len(self.registry),
        }

    def close(self) -> None:
        if self.replans is not None:
            self.replans.close()
        if self.batcher is not None:
            self.batcher.close()


def _timing(t0: float, t1: float, t2: float, t3: float) -> dict[str, float]:
    """Milliseconds spent preparing (map, scan), sampling, selecting, and in total."""
    ms = 1000.0
    return {
        "prepare": (t1 - t0) * ms,
        "sample": (t2 - t1) * ms,
        "select": (t3 - t2) * ms,
        "total": (t3 - t0) * ms,
    }
