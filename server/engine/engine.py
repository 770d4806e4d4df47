"""The inference engine: localize, plan and warm-started replanning on exported models.

All inputs and outputs are metric, in the map frame; `diffnav.maps.MapFrame` converts to
and from the models' normalized frame. Encoded maps are cached per (model, map)
(diffnav_server.engine.encoded_maps), the numpy sampler of diffnav.diffusion drives the ONNX
(or TorchScript) denoiser through the dynamic batcher (diffnav_server.engine.sampling), and
answers are chosen among the usable samples (no collision with the raster, no jump) by a rule
of diffnav.diffusion.posterior (default: the posterior rule), which also gives the pose modes
and the confidence of every answer. This module holds the requests themselves: localize, plan,
sessions' opening and steps, stats. Sessions and their warm starts are in
diffnav_server.engine.replanning, the limits in diffnav_server.engine.limits.
"""

import threading
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
from diffnav_server.engine.answers import Answers
from diffnav_server.engine.batcher import DenoiseBatcher
from diffnav_server.engine.encoded_maps import ModelsAndMaps
from diffnav_server.engine.errors import InvalidError
from diffnav_server.engine.groups import GroupRunner
from diffnav_server.engine.inputs import check_work, finite, goal_pose, goal_tolerance
from diffnav_server.engine.inputs import rng as rng_of
from diffnav_server.engine.inputs import robot_radius as check_radius
from diffnav_server.engine.limits import EngineLimits
from diffnav_server.engine.map_cache import ByteLRU
from diffnav_server.engine.map_store import MapStore
from diffnav_server.engine.replanning import Replanner, Session, _timing
from diffnav_server.engine.sampling import Sampling
from diffnav_server.engine.sessions import SessionStore
from diffnav_server.engine.starts import REAL_MAP_PATHS, Drawn, Starts
from diffnav_server.engine.types import (
    GoalTolerance,
    LocalizeResult,
    Odometry,
    PlanOptions,
    PlanResult,
    Pose,
    ReplanResult,
    Scan,
)
from diffnav_server.registry import Registry

from diffnav.diffusion import usable_paths

MAX_GOAL_NORM = 2.0  # normalized: a goal farther out than half the map's side beyond its edge is a 422


class Engine(ModelsAndMaps, Sampling):
    def __init__(
        self,
        registry: Registry,
        store: MapStore,
        limits: EngineLimits = EngineLimits(),  # noqa: B008 (frozen)
    ):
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
        session=False,
    ) -> Drawn:
        """Candidate paths, which are usable and the rule's choice of start; when the scan fits
        that start poorly, or for a session whenever the scan fits its answer, the localizer
        stage's (diffnav_server.engine.starts).

        `prior(starts (B, 3), usable (B,)) -> log prior (B,) or None` weighs the samples once drawn
        (a relocalizing session's motion prior).
        """
        paths = self._sample(m, enc, self._cond(m, scan_n, goal_n, num_samples), num_samples, steps, rng)
        usable = usable_paths(paths, enc.raster)
        starts = paths[:, 0]  # (B, 3)
        log_prior = None if prior is None else prior(starts, usable)
        choice = self.answers.choose(enc, starts, usable, scan_n, selection, log_prior, native)
        located = self.starts.localized(
            m, map_ref, scan, enc, scan_n, choice, selection, prior, native, rng, always=session
        )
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
            m,
            map_ref,
            scan,
            enc,
            scan_n,
            goal_n,
            opts.num_samples,
            opts.steps,
            rng,
            rule,
            native=native,
            session=tolerance is not None,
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
