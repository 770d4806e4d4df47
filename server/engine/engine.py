"""The inference engine: localize, plan and warm-started replanning on exported models.

All inputs and outputs are metric, in the map frame; `diffnav.maps.MapFrame` converts to
and from the models' normalized frame. Encoded maps are cached per (model, map), the
numpy sampler of diffnav.diffusion drives the ONNX (or TorchScript) denoiser through the
dynamic batcher, and answers are chosen among the usable samples (no collision with the
raster, no jump) by a rule of diffnav.diffusion.posterior (default: the posterior rule), which
also gives the pose modes and the confidence of every answer. Sessions and their warm starts
are in diffnav_server.engine.replanning.
"""

import threading
import time
from contextlib import nullcontext
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from diffnav_server.engine.answers import Answers
from diffnav_server.engine.batcher import DenoiseBatcher
from diffnav_server.engine.errors import InvalidError, OverloadedError, TooLargeError
from diffnav_server.engine.groups import GroupRunner
from diffnav_server.engine.inputs import check_work, finite, goal_pose, goal_tolerance, model_scan
from diffnav_server.engine.inputs import rng as rng_of
from diffnav_server.engine.inputs import robot_radius as check_radius
from diffnav_server.engine.map_cache import ByteLRU
from diffnav_server.engine.map_store import MapStore
from diffnav_server.engine.replanning import Replanner, Session, _timing
from diffnav_server.engine.sessions import SessionStore
from diffnav_server.engine.starts import REAL_MAP_PATHS, Drawn, Starts
from diffnav_server.engine.types import (
    GoalTolerance,
    LocalizeResult,
    MapInfo,
    ModelInfo,
    Odometry,
    PlanOptions,
    PlanResult,
    Pose,
    ReplanResult,
    Scan,
)
from diffnav_server.registry import LoadedModel, Registry

from diffnav.diffusion import (
    EDMSchedule,
    path_collides_raster,
    sample,
    sigma_steps,
    usable_paths,
)
from diffnav.maps import MapFrame, OccupancyMap, resample_to_raster

MAX_GOAL_NORM = 2.0  # normalized: a goal farther out than half the map's side beyond its edge is a 422


@dataclass(frozen=True)
class EngineLimits:
    max_samples: int = 1024  # samples per localize/plan (InvalidError beyond)
    max_steps: int = 100  # denoising steps per request (InvalidError beyond)
    max_map_side: int = 4096  # cells per map side (TooLargeError beyond)
    cache_bytes: int = 256 << 20  # encoded-map cache (features + raster), LRU beyond
    scan_model_bytes: int = 128 << 20  # measurement models of "scan" selection (one per raster), LRU beyond
    clearance_bytes: int = 256 << 20  # posted maps' distance transforms (robot radius, repair), LRU beyond
    native_model_bytes: int = 256 << 20  # real maps' own measurement models (diffnav.metric_scan), LRU beyond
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


class Engine:
    def __init__(self, registry: Registry, store: MapStore, limits: EngineLimits = EngineLimits()):
        self.registry = registry
        self.store = store
        self.limits = limits
        self.cache = ByteLRU(limits.cache_bytes, sizeof=lambda e: e.nbytes)
        self.answers = Answers(limits)
        self.starts = Starts(self)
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

    # --- inputs in the model frame ---------------------------------------------------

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

    def _sample(self, model, enc, cond, num_samples, steps, rng, start=None) -> np.ndarray:
        """Samples from noise; `start` (3,): a known first pose (a localized robot).  # (B, N, 3)"""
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
                start,
            )
        if not np.isfinite(x).all(axis=(1, 2)).any():
            raise InvalidError("the model gave no finite sample: the request's values are out of its range")
        return x

    def _count(self, key: str) -> None:
        with self._lock:
            self._counts[key] += 1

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
        check_work(num_samples, steps, self.limits.max_samples, self.limits.max_steps)
        rule = self.answers.selection(selection)
        rng = rng_of(seed)
        m = self._model(model, prefer="localizer")
        map_id, occ, enc, scan_n = self._prepare(m, map_ref, scan)
        t1 = time.perf_counter()
        starts, usable = self._start_samples(m, enc, scan_n, num_samples, steps, rng)
        t2 = time.perf_counter()
        choice = self.answers.choose(
            enc, starts, usable, scan_n, rule, native=self.answers.native(map_id, occ, enc, scan)
        )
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
            self.answers.modes(enc.frame, choice.modes),
            choice.modes.confidence,
        )

    def _start_samples(self, m, enc, scan_n, num_samples, steps, rng) -> tuple[np.ndarray, np.ndarray]:
        """A localizer's samples and which are usable (not in an obstacle).  # (B, 3), (B,)"""
        x = self._sample(m, enc, self._cond(m, scan_n, None, num_samples), num_samples, steps, rng)
        return x[:, 0], ~path_collides_raster(x[:, :1], enc.raster)

    def _joint(self, model: str | None) -> LoadedModel:
        m = self._model(model)
        if m.kind != "joint":
            raise InvalidError(f"model {m.ref} is a {m.kind} model and cannot plan")
        return m

    def _plan_normalized(
        self,
        m,
        map_ref,
        scan,
        enc,
        scan_n,
        goal_n,
        num_samples,
        steps,
        rng,
        selection,
        prior=None,
        native=None,
    ) -> Drawn:
        """Candidate paths, which are usable and the rule's choice of start; when the scan fits
        that start poorly, the localizer stage's (diffnav_server.engine.starts).

        `prior(starts (B, 3), usable (B,)) -> log prior (B,) or None` weighs the samples once drawn
        (a relocalizing session's motion prior).
        """
        paths = self._sample(m, enc, self._cond(m, scan_n, goal_n, num_samples), num_samples, steps, rng)
        usable = usable_paths(paths, enc.raster)
        starts = paths[:, 0]  # (B, 3)
        log_prior = None if prior is None else prior(starts, usable)
        choice = self.answers.choose(enc, starts, usable, scan_n, selection, log_prior, native)
        located = self.starts.localized(m, map_ref, scan, enc, scan_n, choice, selection, prior, native, rng)
        if located is None and self.starts.off_its_path(paths, choice):
            located = choice  # a real map's search put the start where no sample's path begins
        if located is None:
            return Drawn(paths, usable, choice)
        if native is not None:  # the posted grid's repair finishes the path: a few paths suffice
            num_samples = min(num_samples, REAL_MAP_PATHS)
        return self.starts.drawn_from(m, enc, scan_n, goal_n, located, num_samples, steps, rng)

    def plan(self, map_ref, scan: Scan, goal: Pose, *args, **options) -> PlanResult:
        """A plan from scratch; `args`/`options`: PlanOptions' fields, in its order or by name."""
        answer, _ = self._plan(map_ref, scan, goal, PlanOptions(*args, **options))
        return answer.plan

    def _plan(self, map_ref, scan, goal, opts: PlanOptions, tolerance=None):
        t0 = time.perf_counter()
        check_work(opts.num_samples, opts.steps, self.limits.max_samples, self.limits.max_steps)
        radius = check_radius(opts.robot_radius)
        rule = self.answers.selection(opts.selection)
        rng = rng_of(opts.seed)
        m = self._joint(opts.model)
        goal_m = goal_pose(goal)
        map_id, occ, enc, scan_n = self._prepare(m, map_ref, scan)
        if tolerance is not None:
            tolerance = goal_tolerance(tolerance, occ)
        goal_n = enc.frame.to_norm(goal_m)
        if np.abs(goal_n[:2]).max() > MAX_GOAL_NORM:
            raise InvalidError("the goal lies farther outside the map than half its side")
        t1 = time.perf_counter()
        native = self.answers.native(map_id, occ, enc, scan)
        drawn = self._plan_normalized(
            m, map_ref, scan, enc, scan_n, goal_n, opts.num_samples, opts.steps, rng, rule, native=native
        )
        choice = drawn.choice
        t2 = time.perf_counter()
        path = self.answers.mode_path(drawn.paths, drawn.usable, choice)
        answer = self.answers.answer(
            m, map_id, occ, enc, path, goal_n, choice.modes, tolerance, goal_m, radius
        )
        if opts.return_candidates:
            answer.plan.candidates = [
                [Pose.from_array(p) for p in enc.frame.to_metric(c.astype(np.float64))]
                for c in drawn.paths
                if np.isfinite(c).all()
            ]
        if opts.return_mode_paths:
            answer.plan.mode_paths = [answer.plan.path] + [
                [
                    Pose(*p)
                    for p in enc.frame.to_metric(
                        self.starts.mode_path(m, enc, scan_n, goal_n, drawn, k, opts.steps, rng)
                    ).tolist()
                ]
                for k in range(1, len(choice.modes.weights))
            ]
        self._count("plan")
        answer.plan.timing_ms = _timing(t0, t1, t2, time.perf_counter())
        return answer, (m, map_id, occ, goal_m, tolerance, rule, choice.modes, radius)

    def open_session(
        self, map_ref, scan: Scan, goal: Pose, *args, goal_tolerance: GoalTolerance | None = None, **options
    ) -> tuple[str, PlanResult]:
        """Plan from scratch (PlanOptions as for `plan`) and keep the path for warm-started replans;
        the result carries the session's distance_to_goal and arrived."""
        opts = PlanOptions(*args, **options)
        answer, (m, map_id, occ, goal_m, tolerance, rule, modes, radius) = self._plan(
            map_ref, scan, goal, opts, True if goal_tolerance is None else goal_tolerance
        )
        session = Session(
            model_ref=m.ref,
            map_id=map_id,
            map_ref=map_ref if isinstance(map_ref, str) else occ,
            goal=goal_m,
            tolerance=tolerance,
            robot_radius=radius,
            path=self.answers.horizon_path(answer.path_n, m.manifest.horizon),
            estimate=answer.path_n[0],
            modes=modes,
            num_rays=len(scan.ranges),
            plan_kwargs={"num_samples": opts.num_samples, "steps": opts.steps, "selection": rule},
            rng=np.random.default_rng(None if opts.seed is None else [opts.seed, 1]),
        )
        self.sessions.add(session)
        answer.plan.distance_to_goal, answer.plan.arrived = answer.distance_to_goal, answer.arrived
        return session.id, answer.plan

    def replan(self, session_id: str, scan: Scan, odometry: Odometry | None = None) -> ReplanResult:
        """One step of a robot's session (diffnav_server.engine.replanning): a progress-aware warm
        start, tracked on the scan, relocalized with a motion prior when the scan no longer fits."""
        session = self.sessions.get(session_id)
        odo = None
        if odometry is not None:
            odo = finite(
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
            "scan_model_cache": self.answers.scan_models.stats(),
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
