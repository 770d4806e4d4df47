"""Replanning sessions as a robot drives them: warm starts that follow progress, tracking with
the scan model, relocalization with a motion prior, and arrival.

Per replan, in the model's normalized frame:

1. predict: the last estimate composed with the odometry;
2. warm start: the last path cut at the prediction's projection (diffnav.paths.remaining:
   the part already driven is gone, whatever the motion per replan), re-anchored on the
   prediction, noised to the bundle's replan sigma and denoised, in a group with the other
   sessions replanning at the same time (one graph call);
3. track: the start is the MAP pose under the scan and the odometry (`tracking.track_prior`,
   ScanModel.track, from the warm start's own start and from the prediction; a group's sessions
   on one map in one vectorized pass, after its graph call); the warm start
   is kept when its path is usable (no collision, no jump), its start lies within
   `jump_threshold` of the prediction, and the scan fits the MAP start (scan cost at most
   `track_cost`, in missed rays: a true pose costs ~1-2, a pose 3 pixels off ~20), its path
   cut at the start's projection;
   else, when the scan fits the prediction refined on the likelihood field, the session tracks
   from there (the warm path re-anchored on it, or paths drawn from it when that is blocked);
4. weigh: the session's other pose hypotheses (the opening's modes: a session's plans take
   them from the localizer, diffnav_server.engine.starts) move by the odometry and are weighed
   again by each scan, a discrete Bayes filter (`tracking.reweighed`); when one outweighs the tracked
   start, the session moves onto it and says `relocalized`;
5. relocalize when the scan fits no tracked start: a full plan whose samples are weighted by
   scan likelihood times a motion prior around the prediction (a robot does not teleport); the
   global posterior mode only when no sample near the prediction fits. The answer says
   `relocalized`;
6. arrive: within the session's goal tolerance the path is the estimate and the goal, never a
   loop, and `arrived` once ARRIVAL_CONFIDENCE of the hypotheses' weight is there too (a scan
   that fits a pose far from the goal as well does not end the run: 5 false arrivals in 512
   runs before); closer than `direct_reach` to the goal a collision-free straight segment is
   the path (start-goal distances the joint model never trained on);
7. keep: a path blocked on the posted map gives way to what is left of the session's last
   answer while that is clear, before any repair (Answers.answer: on real maps the model pulls
   each warm start back onto the posted cells). A relocalized session keeps no old path.
"""

import secrets
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from diffnav_server.engine.batcher import DenoiseCall, stack_calls
from diffnav_server.engine.errors import InvalidError
from diffnav_server.engine.tracking import (
    fits_near,
    motion_log_prior,
    odometry_motion,
    reweighed,
    track_prior,
)
from diffnav_server.engine.types import GoalTolerance, ReplanResult

from diffnav.diffusion import usable_paths, warm_start
from diffnav.diffusion.posterior import SCAN_TEMPERATURE, Modes
from diffnav.paths import reanchor, remaining
from diffnav.scan_model import ScanPoints
from diffnav.se2 import compose

TRACK_PATHS = 16  # paths drawn from a tracked start whose warm path is blocked (a plan's 64 cost ~4x)


@dataclass
class Session:
    model_ref: str  # "name@version" of the joint model that planned it
    map_id: str
    map_ref: object  # what the engine needs to re-resolve the map (id or inline OccupancyMap)
    goal: np.ndarray  # (3,) metric goal
    tolerance: GoalTolerance  # metric
    robot_radius: float  # meters kept clear of every obstacle cell of the posted map
    path: np.ndarray  # (N, 3) last path, normalized frame
    estimate: np.ndarray  # (3,) the last answer's start pose, normalized frame
    modes: Modes  # the last answer's start modes, normalized frame (reweighed by each tracked scan)
    num_rays: int  # the scan length the session opened with (a robot's LIDAR does not change)
    plan_kwargs: dict  # num_samples, steps and selection (the rule) of the opening plan, for relocalization
    # The replans' noise, one stream per session: a seeded session replays the same replans for
    # the same calls (a fresh generator per replan costs a SeedSequence hash, ~30 us).
    rng: np.random.Generator = field(default_factory=np.random.default_rng)
    seq: int = 0
    id: str = field(default_factory=lambda: secrets.token_hex(12))
    last_used: float = field(default_factory=time.monotonic)
    lock: threading.Lock = field(default_factory=threading.Lock)  # one replan at a time per session


class RowRngs:
    """Stacked rows' own generators behind one `standard_normal`: each row draws its noise from
    its session's rng, so a replan does not depend on which replans share its group."""

    def __init__(self, rngs: list[np.random.Generator]):
        self.rngs = rngs

    def standard_normal(self, shape) -> np.ndarray:
        if shape[0] != len(self.rngs):
            raise ValueError(f"{len(self.rngs)} generators cannot draw {shape[0]} rows")
        return np.array([rng.standard_normal(shape[1:]) for rng in self.rngs])  # (B, ...); np.stack costs 5x


@dataclass
class WarmStart:
    """One replan's inputs to a grouped warm start (normalized frame)."""

    model: object  # LoadedModel
    enc: object  # EncodedMap
    scan_n: np.ndarray  # (R,) model scan
    goal_n: np.ndarray  # (3,)
    previous: np.ndarray  # (N, 3) what is left of the session's last path, from the prediction on
    predicted: np.ndarray  # (3,) the odometry-predicted pose
    rng: np.random.Generator  # the session's (its replans' noise stream)
    # The odometry prior of the tracking (tracking.track_prior) and the scan on the raster; None:
    # a real map's, tracked on its own cells after the group.
    prior: tuple[np.ndarray, np.ndarray] | None = None
    points: ScanPoints | None = None


@dataclass
class Warmed:
    """A warm start's outcome: its path, whether it passed the checks (else: relocalize), and the
    tracked start (None where the request had no raster points)."""

    path: np.ndarray  # (N, 3) float32, normalized
    ok: bool  # usable, and its start within jump_threshold of the prediction
    start: np.ndarray | None = None  # (3,) the MAP start (ScanModel.track)
    cost: float = np.inf  # the scan's cost there


class Replanner:
    """The engine's sessions: open, replan (grouped warm starts), close."""

    def __init__(self, engine):
        self.engine = engine  # its models, maps, sampler, choice and collision checks

    def warm_starts(self, requests: list[WarmStart]) -> list[Warmed]:
        """Warm starts of several sessions: one graph call per model (its maps' features stacked),
        and the checks once per map. The call goes to the graph itself, not through the batcher:
        a group is a stack already, and beside the batcher's calls it runs on the other core."""
        eng = self.engine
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
                    DenoiseCall(m, eng._cond(m, r.scan_n, r.goal_n, 1), r.enc.features, r.enc.key, 1)
                    for r in group
                ]
            )
            features = {name: cond.pop(name) for name in group[0].enc.features}
            previous = np.stack([r.previous for r in group]).astype(np.float64)  # (G, N, 3)
            predicted = np.stack([r.predicted for r in group])  # (G, 3)
            paths = warm_start(
                eng._denoiser(m, features, None, batched=False),
                cond,
                reanchor(previous, predicted),  # (G, N, 3)
                sampler.replan_sigma,
                sampler.replan_steps,
                eng._schedule(m),
                RowRngs([r.rng for r in group]),
                sampler.solver_for(sampler.replan_steps),
            )
            # The re-anchored paths may touch an obstacle: the denoising step is what pulls them
            # clear, so only its output is checked.
            close = np.hypot(*(paths[:, 0, :2] - predicted[:, :2]).T) <= eng.limits.jump_threshold  # (G,)
            by_map: dict[tuple, list[int]] = {}  # encoded map -> its positions in the group
            for j, r in enumerate(group):
                by_map.setdefault(r.enc.key, []).append(j)
            for js in by_map.values():
                usable = usable_paths(paths[js], group[js[0]].enc.raster)  # (k,)
                starts, costs = self._track([group[j] for j in js], paths[js])
                for n, j in enumerate(js):
                    out[rows[j]] = Warmed(paths[j], bool(close[j] and usable[n]), starts[n], costs[n])
        return out

    def _track(self, group: list[WarmStart], paths: np.ndarray) -> tuple[list, np.ndarray]:
        """The MAP starts of one map's warm starts, all at once (ScanModel.track): each from its
        path's start and from its prediction, under the scan and the odometry, so that drift along
        weak directions is held.  # (k, N, 3) -> k starts (3,) or None, (k,) costs"""
        tracked = [n for n, r in enumerate(group) if r.points is not None]
        starts, costs = [None] * len(group), np.full(len(group), np.inf)
        if tracked:
            mine = [group[n] for n in tracked]
            # The model's start and the odometry's, per robot.  # (t, 2, 3)
            candidates = np.stack([[paths[n, 0], r.predicted] for n, r in zip(tracked, mine, strict=True)])
            means, inv_sigmas = zip(*(r.prior for r in mine), strict=True)
            prior = (np.stack(means), np.stack(inv_sigmas))  # (t, 3) each
            scan_model = self.engine.answers.scan_model(mine[0].enc)
            found, costs[tracked] = scan_model.track(candidates, prior, [r.points for r in mine])
            for n, start in zip(tracked, found, strict=True):
                starts[n] = start
        return starts, costs

    def replan(self, session: Session, scan, odometry: np.ndarray | None) -> ReplanResult:
        eng = self.engine
        t0 = time.perf_counter()
        m = eng.registry.get(session.model_ref)
        _, occ, enc, scan_n = eng._prepare(m, session.map_ref, scan)
        if len(scan.ranges) != session.num_rays:
            raise InvalidError(
                f"the scan has {len(scan.ranges)} rays; this session's scans have {session.num_rays}"
            )
        motion = odometry_motion(odometry, enc.frame)
        predicted = compose(session.estimate, motion)  # (3,)
        goal_n = enc.frame.to_norm(session.goal)
        previous = remaining(session.path.astype(np.float64), predicted)  # (N, 3)
        native = eng.answers.native(session.map_id, occ, enc, scan)
        # The scan is judged on a real map's own cells (a model pixel of it is 0.2-0.5 m), else on
        # the raster, where the group tracks it (Replanner._track).
        if native is not None:
            scan_model, points = native, native.points
            request = WarmStart(m, enc, scan_n, goal_n, previous, predicted, session.rng)
        else:
            scan_model, points = eng.answers.scan_model(enc), eng.answers.scan_points(scan_n)
            prior = track_prior(predicted, motion)
            request = WarmStart(m, enc, scan_n, goal_n, previous, predicted, session.rng, prior, points)
        t1 = time.perf_counter()
        warmed = eng.replans.run(request) if eng.replans is not None else self.warm_starts([request])[0]
        path = warmed.path.astype(np.float64)
        if native is not None:  # its own cells put the pose below a model pixel
            tracked = warmed.ok and native.cost(path[:1])[0] <= eng.limits.track_cost
            if tracked:
                path = reanchor(path, native.refine(path[0])[0])
        else:  # the MAP start, tracked in the group
            tracked = warmed.ok and warmed.cost <= eng.limits.track_cost
            if tracked:  # from its projection on: no hook back
                path = reanchor(remaining(path, warmed.start), warmed.start)
        if not tracked:  # the path from the prediction refined on the same model (None: fits neither)
            path = self._track_prediction(
                session, m, enc, scan_n, goal_n, predicted, warmed, scan_model, points, native
            )
            tracked = path is not None
        switched = False
        if tracked:
            temperature = SCAN_TEMPERATURE if native is None else native.temperature  # as modes were weighed
            modes, switched = reweighed(session.modes, motion, path[0], scan_model, points, temperature)
            if switched:  # the scans since the opening fit another hypothesis better
                steps = session.plan_kwargs["steps"]
                path = eng.starts.path_from(
                    m, enc, scan_n, goal_n, modes.poses[0], TRACK_PATHS, steps, session.rng
                )
        else:
            eng._count("replan_fallbacks")
            path, modes = self._relocalize(session, m, enc, scan, scan_n, goal_n, predicted, motion, native)
        t2 = time.perf_counter()
        result = eng.answers.answer(
            m,
            session.map_id,
            occ,
            enc,
            path,
            goal_n,
            modes,
            session.tolerance,
            session.goal,
            session.robot_radius,
            previous=session.path if tracked and not switched else None,  # relocalized: no old path
        )
        session.path = eng.answers.horizon_path(result.path_n, m.manifest.horizon)
        session.estimate, session.modes = result.path_n[0], modes
        session.seq += 1
        eng._count("replan")
        timing = _timing(t0, t1, t2, time.perf_counter())
        plan = result.plan
        return ReplanResult(
            plan.path,
            plan.start,
            plan.collision_free,
            session.seq,
            timing,
            warm_start=tracked and not switched,
            modes=plan.modes,
            confidence=plan.confidence,
            distance_to_goal=result.distance_to_goal,
            arrived=result.arrived,
            relocalized=switched or not tracked,
        )

    def _track_prediction(
        self, session, m, enc, scan_n, goal_n, predicted, warmed, scan_model, points, native
    ):
        """The warm start drifted off the scan or its path is blocked; the robot may still be where
        odometry says: the prediction refined on the likelihood field. When the scan fits it, the
        session keeps tracking from there: the warm path re-anchored on it if usable (on a real map
        always: the answer is repaired on the posted cells, which the coarse raster only
        approximates), else TRACK_PATHS paths drawn from it (the joint model's path part, imputed
        start). None: the scan fits neither.

        Floor plans (the joint model's warm starts drift there): without this, 79% of replans
        relocalized and most relocalizations went astray."""
        eng = self.engine
        start, cost = scan_model.refine(predicted, points)
        if cost > eng.limits.track_cost:
            return None
        path = reanchor(warmed.path.astype(np.float64), start)
        if native is not None or usable_paths(path[None], enc.raster)[0]:
            return path
        steps = session.plan_kwargs["steps"]
        return eng.starts.path_from(m, enc, scan_n, goal_n, start, TRACK_PATHS, steps, session.rng)

    def _relocalize(self, session, m, enc, scan, scan_n, goal_n, predicted, motion, native):
        """A full plan from noise, its samples weighted by scan likelihood times the motion prior
        around the prediction; by scan likelihood alone (the global mode) when no sample near the
        prediction fits. -> the path (N, 3) and the start modes."""
        eng = self.engine
        kw = session.plan_kwargs
        driven = float(np.hypot(motion[0], motion[1]))

        def prior(starts, usable):
            starts = starts.astype(np.float64)  # (S, 3)
            costs = eng.answers.scan_model(enc).cost(starts, eng.answers.scan_points(scan_n))
            if fits_near(costs, usable, starts, predicted, driven, eng.limits.track_cost):
                return motion_log_prior(starts, predicted, driven)
            return None

        drawn = eng._plan_normalized(
            m,
            session.map_ref,
            scan,
            enc,
            scan_n,
            goal_n,
            kw["num_samples"],
            kw["steps"],
            session.rng,
            kw["selection"],
            prior,
            native,
            session=True,
        )
        return eng.answers.mode_path(drawn.paths, drawn.usable, drawn.choice), drawn.choice.modes


def _timing(t0: float, t1: float, t2: float, t3: float) -> dict[str, float]:
    """Milliseconds spent preparing (map, scan), sampling, selecting, and in total."""
    ms = 1000.0
    return {
        "prepare": (t1 - t0) * ms,
        "sample": (t2 - t1) * ms,
        "select": (t3 - t2) * ms,
        "total": (t3 - t0) * ms,
    }
