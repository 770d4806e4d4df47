"""The inference engine: localize, plan and warm-started replanning on exported models.

All inputs and outputs are metric, in the map frame; `diffnav.maps.MapFrame` converts to
and from the models' normalized frame. Encoded maps are cached per (model, map), the
numpy sampler of diffnav.diffusion drives the ONNX (or TorchScript) denoiser through the
dynamic batcher, and answers are chosen among the usable samples (no collision with the
raster, no jump) by a rule of diffnav.diffusion.posterior (default: the posterior rule), which
also gives the pose modes and the confidence of every answer. Sessions and their warm starts
are in diffnav_server.engine.replanning.
"""

import functools
import math
import threading
import time
from contextlib import nullcontext
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from diffnav_server.engine.batcher import DenoiseBatcher
from diffnav_server.engine.errors import InvalidError, OverloadedError, TooLargeError
from diffnav_server.engine.groups import GroupRunner
from diffnav_server.engine.map_cache import ByteLRU
from diffnav_server.engine.map_store import MapStore
from diffnav_server.engine.replanning import Replanner, Session, _timing, path_distance
from diffnav_server.engine.sessions import SessionStore
from diffnav_server.engine.types import (
    GoalTolerance,
    LocalizeResult,
    MapInfo,
    Mode,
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
    EDMSchedule,
    path_collides_raster,
    sample,
    shortest_agreeing,
    sigma_steps,
    usable_paths,
)
from diffnav.diffusion.posterior import RULES, Choice, Modes, choose
from diffnav.footprint import ClearanceMap, repair_path
from diffnav.maps import MapFrame, OccupancyMap, resample_to_raster
from diffnav.paths import reanchor, straight
from diffnav.scan_model import ScanModel, ScanPoints
from diffnav.se2 import wrap_angle

MAX_ROBOT_RADIUS = 100.0  # meters: a larger robot radius is a 422


@dataclass(frozen=True)
class EngineLimits:
    max_samples: int = 1024  # samples per localize/plan (InvalidError beyond)
    max_steps: int = 100  # denoising steps per request (InvalidError beyond)
    max_map_side: int = 4096  # cells per map side (TooLargeError beyond)
    cache_bytes: int = 256 << 20  # encoded-map cache (features + raster), LRU beyond
    scan_model_bytes: int = 128 << 20  # measurement models of "scan" selection (one per raster), LRU beyond
    clearance_bytes: int = 256 << 20  # posted maps' distance transforms (robot radius, repair), LRU beyond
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
    # A replan keeps tracking while the scan fits its start within this cost (missed rays; a true
    # pose costs ~1-2, one 1 pixel off 3-10, 3 pixels off ~20): beyond, the session relocalizes.
    track_cost: float = 12.0
    # Closer than this to the goal (normalized; 0.2 = 10% of the map side, shorter than the joint
    # model's training paths) a collision-free straight segment is the path.
    direct_reach: float = 0.2
    default_selection: str = "posterior"  # the rule of requests that name none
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


class Engine:
    def __init__(self, registry: Registry, store: MapStore, limits: EngineLimits = EngineLimits()):
        self.registry = registry
        self.store = store
        self.limits = limits
        self.cache = ByteLRU(limits.cache_bytes, sizeof=lambda e: e.nbytes)
        self.scan_models = ByteLRU(limits.scan_model_bytes, sizeof=lambda e: e.nbytes)
        self.clearances = ByteLRU(limits.clearance_bytes, sizeof=lambda e: e.nbytes)
        self.sessions = SessionStore(limits.max_sessions, limits.session_idle_s)
        self.batcher = (
            DenoiseBatcher(limits.max_batch, limits.batch_delay_ms / 1000.0, limits.max_queue)
            if limits.batching
            else None
        )
        # Concurrent replans run as groups (one vectorized warm start), unless batching is off.
        self.replanner = Replanner(self)
        self.replans = (
            GroupRunner(self.replanner.warm_starts, limits.max_batch, limits.max_queue, limits.replan_workers)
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
        self.clearances.discard(lambda key: key == map_id)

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

    # --- choosing answers -------------------------------------------------------------

    def _selection(self, selection) -> str:
        """The request's rule; None (absent): the server's default."""
        rule = self.limits.default_selection if selection is None else selection
        if rule not in RULES:
            raise InvalidError(f"selection must be one of {list(RULES)} or null, got {selection!r}")
        return rule

    def _scan_model(self, enc: EncodedMap) -> ScanModel:
        """The raster's LIDAR measurement model (diffnav.scan_model), built once per raster."""
        key = (enc.key[2], enc.raster.shape)
        return self.scan_models.get_or_compute(key, lambda: ScanModel(enc.raster))

    @staticmethod
    def _scan_points(scan_n: np.ndarray) -> ScanPoints:
        return ScanPoints.from_scan(np.where(scan_n >= NO_HIT_RANGE, np.inf, scan_n))

    def _choose(self, enc, starts, usable, scan_n, selection: str, log_prior=None) -> Choice:
        """The rule's answer among the start poses.  # (B, 3), (B,) bool"""
        return choose(selection, starts, usable, self._scan_model(enc), self._scan_points(scan_n), log_prior)

    @staticmethod
    def _modes(frame: MapFrame, modes: Modes) -> list[Mode]:
        """Modes in the map frame: poses to metric, position spreads scaled, heading spreads as they are."""
        poses = frame.to_metric(modes.poses).tolist()  # (K, 3)
        spreads = np.column_stack([frame.range_to_metric(modes.spreads[:, :2]), modes.spreads[:, 2]]).tolist()
        return [
            Mode(Pose(*pose), weight, Pose(*spread))
            for pose, weight, spread in zip(poses, modes.weights.tolist(), spreads, strict=True)
        ]

    @staticmethod
    def _arrived(frame: MapFrame, start_n: np.ndarray, goal_m: np.ndarray, tolerance: GoalTolerance) -> bool:
        start = frame.to_metric(start_n)
        near = np.hypot(*(start[:2] - goal_m[:2])) <= tolerance.xy
        return bool(
            near and (tolerance.theta is None or abs(wrap_angle(start[2] - goal_m[2])) <= tolerance.theta)
        )

    def _finish(self, occ, enc, path_n, goal_n, tolerance=None, goal_m=None) -> tuple[np.ndarray, bool]:
        """The path a robot gets, and whether it has arrived (sessions only, with a tolerance).

        Arrived: the estimate and the goal. Closer than direct_reach to the goal: the straight
        segment when it is free on the raster and on the map itself (the joint model never saw so
        short a path, and loops on it). Otherwise the model's path.  # (N, 3) -> (N', 3), bool
        """
        start = path_n[0]
        if tolerance is not None and self._arrived(enc.frame, start, goal_m, tolerance):
            return np.stack([start, goal_n]), True
        if np.hypot(*(goal_n[:2] - start[:2])) <= self.limits.direct_reach:
            line = straight(start, goal_n, len(path_n))  # (N, 3)
            line[0] = start
            if (
                usable_paths(line[None], enc.raster)[0]
                and not _collides_metric(occ, enc.frame.to_metric(line)[None])[0]
            ):
                return line, False
        return path_n, False

    def _clearance(self, map_id: str, occ: OccupancyMap) -> ClearanceMap:
        """The map's distance transform at its own resolution (diffnav.footprint), built once per map."""
        return self.clearances.get_or_compute(map_id, lambda: ClearanceMap(occ))

    def _answer(
        self, m, map_id, occ, enc, path_n, goal_n, modes: Modes, tolerance=None, goal_m=None, radius=0.0
    ) -> "Answer":
        """The metric answer to a plan or replan from its normalized path and start modes.

        The path is judged on the posted map at its own resolution: with a robot radius by the
        exact clearance check, else by the cheap raster check; a blocked path is repaired locally
        there (diffnav.footprint.repair_path) and `collision_free` says whether that worked.
        """
        path_n, arrived = self._finish(
            occ, enc, np.asarray(path_n, dtype=np.float64), goal_n, tolerance, goal_m
        )
        metric = enc.frame.to_metric(path_n)  # (N', 3)
        free = True
        if radius > 0.0 or _collides_metric(occ, metric[None])[0]:
            repaired, free = repair_path(self._clearance(map_id, occ), metric, radius)
            if free:
                metric, path_n = repaired, enc.frame.to_norm(repaired)
        poses = [Pose(*p) for p in metric.tolist()]  # N' Poses, without a float() per number
        plan = PlanResult(
            poses,
            poses[0],
            free,
            None,
            m.ref,
            modes=self._modes(enc.frame, modes),
            confidence=modes.confidence,
        )
        return Answer(plan, path_n, path_distance(metric), arrived)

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
        selection: str | None = None,
    ) -> LocalizeResult:
        """Global localization; with no model named, the default localizer if one is loaded."""
        t0 = time.perf_counter()
        self._check_work(num_samples, steps)
        rule = self._selection(selection)
        rng = self._rng(seed)
        m = self._model(model, prefer="localizer")
        _, _, enc, scan_n = self._prepare(m, map_ref, scan)
        t1 = time.perf_counter()
        x = self._sample(m, enc, self._cond(m, scan_n, None, num_samples), num_samples, steps, rng)
        t2 = time.perf_counter()
        starts = x[:, 0]  # (B, 3)
        choice = self._choose(enc, starts, ~path_collides_raster(x[:, :1], enc.raster), scan_n, rule)
        samples = None
        if return_samples:  # non-finite samples (possible for extreme inputs) cannot be sent
            metric = enc.frame.to_metric(starts.astype(np.float64))  # (B, 3)
            samples = [
                (Pose.from_array(p), float(d))
                for p, d in zip(metric, choice.density, strict=True)
                if np.isfinite(p).all()
            ]
        self._count("localize")
        t3 = time.perf_counter()
        return LocalizeResult(
            Pose.from_array(enc.frame.to_metric(choice.start)),
            samples,
            m.ref,
            _timing(t0, t1, t2, t3),
            self._modes(enc.frame, choice.modes),
            choice.modes.confidence,
        )

    def _joint(self, model: str | None) -> LoadedModel:
        m = self._model(model)
        if m.kind != "joint":
            raise InvalidError(f"model {m.ref} is a {m.kind} model and cannot plan")
        return m

    def _plan_normalized(self, m, enc, scan_n, goal_n, num_samples, steps, rng, selection, log_prior=None):
        """Candidate paths (B, N, 3), which are usable (B,) and the rule's choice of start."""
        paths = self._sample(m, enc, self._cond(m, scan_n, goal_n, num_samples), num_samples, steps, rng)
        usable = usable_paths(paths, enc.raster)
        return paths, usable, self._choose(enc, paths[:, 0], usable, scan_n, selection, log_prior)

    @staticmethod
    def _mode_path(paths, usable, choice: Choice, k: int = 0) -> np.ndarray:
        """Mode k's path: the shortest usable path from its best start (the answer's own for
        mode 0, re-anchored on the possibly refined start).  # (N, 3) normalized"""
        index = choice.index if k == 0 else choice.modes.best(choice.score, k)
        path = paths[shortest_agreeing(paths, usable, index)].astype(np.float64)
        return reanchor(path, choice.start) if k == 0 else path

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
        selection: str | None = None,
        return_mode_paths: bool = False,
        robot_radius: float = 0.0,
    ) -> PlanResult:
        answer, _ = self._plan(
            map_ref,
            scan,
            goal,
            num_samples,
            steps,
            seed,
            model,
            return_candidates,
            selection,
            return_mode_paths,
            robot_radius=robot_radius,
        )
        return answer.plan

    def _plan(
        self,
        map_ref,
        scan,
        goal,
        num_samples,
        steps,
        seed,
        model,
        return_candidates,
        selection,
        return_mode_paths=False,
        tolerance=None,
        robot_radius=0.0,
    ):
        t0 = time.perf_counter()
        self._check_work(num_samples, steps)
        robot_radius = self._radius(robot_radius)
        rule = self._selection(selection)
        rng = self._rng(seed)
        m = self._joint(model)
        goal_m = _finite("goal", Pose.to_array(goal) if isinstance(goal, Pose) else goal)
        if goal_m.shape != (3,):
            raise InvalidError("goal must be a pose (x, y, theta)")
        goal_m = np.array([goal_m[0], goal_m[1], wrap_angle(goal_m[2])])  # models know wrapped headings
        map_id, occ, enc, scan_n = self._prepare(m, map_ref, scan)
        if tolerance is not None:
            tolerance = self._tolerance(tolerance, occ)
        goal_n = enc.frame.to_norm(goal_m)
        t1 = time.perf_counter()
        paths, usable, choice = self._plan_normalized(m, enc, scan_n, goal_n, num_samples, steps, rng, rule)
        t2 = time.perf_counter()
        path = self._mode_path(paths, usable, choice)
        answer = self._answer(
            m, map_id, occ, enc, path, goal_n, choice.modes, tolerance, goal_m, robot_radius
        )
        if return_candidates:
            answer.plan.candidates = [
                [Pose.from_array(p) for p in enc.frame.to_metric(c.astype(np.float64))]
                for c in paths
                if np.isfinite(c).all()
            ]
        if return_mode_paths:
            answer.plan.mode_paths = [answer.plan.path] + [
                [Pose(*p) for p in enc.frame.to_metric(self._mode_path(paths, usable, choice, k)).tolist()]
                for k in range(1, len(choice.modes.weights))
            ]
        self._count("plan")
        answer.plan.timing_ms = _timing(t0, t1, t2, time.perf_counter())
        return answer, (m, map_id, occ, goal_m, tolerance, rule, choice.modes, robot_radius)

    @staticmethod
    def _radius(robot_radius) -> float:
        """The robot's radius in meters, checked (0: a point robot)."""
        radius = float(_finite("robot_radius", robot_radius))
        if not 0.0 <= radius <= MAX_ROBOT_RADIUS:
            raise InvalidError(f"robot_radius must be in [0, {MAX_ROBOT_RADIUS}] meters, got {radius}")
        return radius

    @staticmethod
    def _tolerance(tolerance, occ: OccupancyMap) -> GoalTolerance:
        """A session's goal tolerance, checked; True: the default (2% of the map's longer side)."""
        if tolerance is True:
            return GoalTolerance(0.02 * max(occ.grid.shape) * occ.resolution)
        if not isinstance(tolerance, GoalTolerance):
            raise InvalidError(f"goal_tolerance must be a GoalTolerance, got {type(tolerance).__name__}")
        xy = _finite("goal_tolerance.xy", tolerance.xy)
        theta = None if tolerance.theta is None else _finite("goal_tolerance.theta", tolerance.theta)
        if xy <= 0 or (theta is not None and theta <= 0):
            raise InvalidError("goal_tolerance values must be > 0")
        return GoalTolerance(float(xy), None if theta is None else float(theta))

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
        selection: str | None = None,
        goal_tolerance: GoalTolerance | None = None,
        return_mode_paths: bool = False,
        robot_radius: float = 0.0,
    ) -> tuple[str, PlanResult]:
        """Plan from scratch and keep the path for warm-started replans; the result carries the
        session's distance_to_goal and arrived."""
        answer, (m, map_id, occ, goal_m, tolerance, rule, modes, radius) = self._plan(
            map_ref,
            scan,
            goal,
            num_samples,
            steps,
            seed,
            model,
            return_candidates,
            selection,
            return_mode_paths,
            True if goal_tolerance is None else goal_tolerance,
            robot_radius,
        )
        session = Session(
            model_ref=m.ref,
            map_id=map_id,
            map_ref=map_ref if isinstance(map_ref, str) else occ,
            goal=goal_m,
            tolerance=tolerance,
            robot_radius=radius,
            path=self._horizon_path(answer.path_n, m.manifest.horizon),
            estimate=answer.path_n[0],
            modes=modes,
            num_rays=len(scan.ranges),
            plan_kwargs={"num_samples": num_samples, "steps": steps, "seed": seed, "selection": rule},
            rng=np.random.default_rng(None if seed is None else [seed, 1]),
        )
        self.sessions.add(session)
        answer.plan.distance_to_goal, answer.plan.arrived = answer.distance_to_goal, answer.arrived
        return session.id, answer.plan

    @staticmethod
    def _horizon_path(path_n: np.ndarray, horizon: int) -> np.ndarray:
        """A returned path as the model's horizon of poses (an arrived answer has 2).  # (N, 3) float32"""
        if len(path_n) == horizon:
            return path_n.astype(np.float32)
        return straight(path_n[0], path_n[-1], horizon).astype(np.float32)

    def replan(self, session_id: str, scan: Scan, odometry: Odometry | None = None) -> ReplanResult:
        """One step of a robot's session (diffnav_server.engine.replanning): a progress-aware warm
        start, tracked on the scan, relocalized with a motion prior when the scan no longer fits."""
        session = self.sessions.get(session_id)
        odo = None
        if odometry is not None:
            odo = _finite(
                "odometry", Odometry.to_array(odometry) if isinstance(odometry, Odometry) else odometry
            )
        with session.lock:
            return self.replanner.replan(session, scan, odo)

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


@dataclass
class Answer:
    """A plan or replan answer with what sessions keep of it."""

    plan: PlanResult
    path_n: np.ndarray  # (N', 3) the returned path, normalized
    distance_to_goal: float  # meters along the returned path
    arrived: bool
