"""From samples to the answer a robot gets: the selection rule's choice with its pose modes, and
the path as it leaves the engine (arrival, the last stretch, the posted map's own resolution).

One `Answers` per engine holds what these need per map, cached: the raster's LIDAR measurement
model (diffnav.scan_model), the posted map's own one (diffnav.metric_scan, real maps) with its
search pyramid (diffnav.scan_search), and its distance transform (diffnav.footprint).
"""

from dataclasses import dataclass

import numpy as np
from diffnav_server.engine.errors import InvalidError
from diffnav_server.engine.inputs import scan_arrays
from diffnav_server.engine.map_cache import ByteLRU
from diffnav_server.engine.types import GoalTolerance, Mode, PlanResult, Pose

from diffnav.constants import CELL, NO_HIT_RANGE
from diffnav.diffusion import path_collides_raster, shortest_agreeing, usable_paths
from diffnav.diffusion.posterior import RULES, Choice, Modes, choose, find_modes, log_weights
from diffnav.diffusion.selection import kde_select
from diffnav.footprint import ClearanceMap
from diffnav.maps import MapFrame, OccupancyMap
from diffnav.metric_scan import MetricScanModel, metric_scan_points
from diffnav.path_repair import path_rest, repair_path
from diffnav.paths import arclength, reanchor, straight
from diffnav.scan_model import ScanModel, ScanPoints
from diffnav.scan_search import ScanSearch, locate
from diffnav.se2 import wrap_angle

# A session arrives when this much of its pose modes' weight is within the goal tolerance: the
# contract's level for a confident answer (API.md v1.1, modes).
ARRIVAL_CONFIDENCE = 0.9
NATIVE_FACTOR = 2.0  # a map posted finer than half a model pixel is judged on its own cells too
NATIVE_REFINE = 48  # samples of lowest native cost refined there (a session's motion-prior choice)
NATIVE_SEEDS = 16  # samples of lowest native cost searched around (diffnav.scan_search)
NATIVE_SEED_RAYS = 64  # rays of the scan that rank the samples for seeding
# A best fit costing more than this per return (missed rays; a true pose costs ~0.01-0.02 at
# 2 cm noise, a wrong one 0.3-1) searches again from a finer root.
NATIVE_RETRY = 0.15
# Native cost per e-fold of a hypothesis' weight: the native cost is far sharper than the
# raster's (a true pose ~1, a wrong one ~10+ for 64 rays), so its modes use their own temperature.
NATIVE_TEMPERATURE = 1.0
NATIVE_SEARCH = True  # False: session 7's stage (the best NATIVE_REFINE samples refined, no search)


@dataclass
class PostedModels:
    """A real map's own measurement model and its search pyramid, cached together per map."""

    model: MetricScanModel
    search: ScanSearch

    @classmethod
    def build(cls, occ: OccupancyMap) -> "PostedModels":
        model = MetricScanModel(occ)
        return cls(model, ScanSearch.from_metric_model(model))

    @property
    def nbytes(self) -> int:
        return self.model.nbytes + self.search.nbytes


class NativeScan:
    """A posted map's own measurement model (diffnav.metric_scan) behind ScanModel's interface:
    normalized poses in and out, the robot's own scan (all its rays, metric) inside."""

    def __init__(
        self, posted: PostedModels, frame: MapFrame, points: ScanPoints, few: ScanPoints | None = None
    ):
        """`few`: the scan thinned to NATIVE_SEED_RAYS rays, to rank the samples (a 720-ray
        scan's free-space checks for 256 samples cost more than the search); default `points`."""
        self.model, self.search, self.frame, self.points = posted.model, posted.search, frame, points
        self.few = points if few is None else few

    def cost(self, poses: np.ndarray, points=None, free_for=None) -> np.ndarray:
        """# (S, 3) normalized -> (S,) in missed rays (every free-space check: no pruning here)"""
        return self.model.cost(self.frame.to_metric(poses), self.points)

    def refine(self, pose: np.ndarray, points=None) -> tuple[np.ndarray, float]:
        refined, cost = self.model.refine(self.frame.to_metric(pose)[None], self.points)
        return self.frame.to_norm(refined[0]), float(cost[0])

    def refine_many(self, poses: np.ndarray, points=None) -> tuple[np.ndarray, np.ndarray]:
        """# (S, 3) normalized -> (S, 3) refined at native resolution, (S,) costs"""
        refined, costs = self.model.refine(self.frame.to_metric(np.asarray(poses, np.float64)), self.points)
        return self.frame.to_norm(refined), costs

    def prefine(self, starts: np.ndarray, usable: np.ndarray, k: int) -> np.ndarray:
        """The starts with the k usable ones of lowest cost refined at native resolution: a model
        pixel of a real map is 0.2-0.5 m, and a pose that close is in the refinement's basin.  # (S, 3)"""
        metric = self.frame.to_metric(np.asarray(starts, np.float64))
        costs = self.model.cost(metric, self.points)  # (S,)
        pool = np.flatnonzero(usable & np.isfinite(costs))
        pool = pool if pool.size else np.flatnonzero(np.isfinite(costs))
        top = pool[np.argsort(costs[pool], kind="stable")[:k]]
        refined, _ = self.model.refine(metric[top], self.points)
        out = np.array(starts, np.float64)
        out[top] = self.frame.to_norm(refined)
        return out

    @property
    def temperature(self) -> float:
        """Native scan cost per e-fold of likelihood (NATIVE_TEMPERATURE was set on 64-ray scans)."""
        return NATIVE_TEMPERATURE * max(1.0, len(self.points.hit_range) / 64.0)

    def choose(self, starts: np.ndarray, usable: np.ndarray) -> Choice:
        """The answer from the posted map's own cells: the samples are proposals, not the posterior.

        The NATIVE_SEEDS usable samples of lowest native cost are searched around,
        in one bounded search of the whole map (diffnav.scan_search.locate). Each distinct refined
        pose is a hypothesis (a local optimum of the native cost) weighed exp(-cost /
        NATIVE_TEMPERATURE per 64 returns): the model's density is not trusted on maps it never saw at that
        scale. A hypothesis takes the slot of the sample nearest it (so a plan's path is that
        sample's), the other samples are in no mode; the answer is the lowest-cost hypothesis of
        the heaviest mode, so it lies in modes[0].  # (S, 3) normalized, (S,) bool
        """
        starts = np.asarray(starts, np.float64)
        metric = self.frame.to_metric(starts)  # (S, 3)
        costs = self.model.cost(metric, self.few)  # (S,)
        pool = np.flatnonzero(usable & np.isfinite(costs))
        pool = pool if pool.size else np.flatnonzero(np.isfinite(costs))
        seeds = metric[pool[np.argsort(costs[pool], kind="stable")[:NATIVE_SEEDS]]]  # (M, 3)
        hyp, hyp_cost, _ = locate(self.model, self.search, self.points, seeds, retry=NATIVE_RETRY)
        _, density = kde_select(starts, usable)
        if not len(hyp):  # under 3 returns, or every pose in an obstacle: the samples' own choice
            return choose("scan", self.prefine(starts, usable, NATIVE_REFINE), usable, self, self.points)
        hyp, hyp_cost = hyp[: len(starts)], hyp_cost[: len(starts)]
        slots = _nearest_slots(metric, hyp)  # (C,) distinct sample indices
        poses = starts.copy()
        poses[slots] = self.frame.to_norm(hyp)
        pool_cost = np.full(len(starts), np.inf)
        pool_cost[slots] = hyp_cost
        held = np.zeros(len(starts), bool)
        held[slots] = True
        logw = log_weights(pool_cost, held, temperature=self.temperature)
        modes = find_modes(poses, logw)
        score = -pool_cost
        index = modes.best(score)
        return Choice(index, poses[index], density, score, modes)


def _nearest_slots(samples: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """For each pose in turn, the nearest sample (xy; non-finite samples last) not taken by an
    earlier one.  # (S, 3), (C <= S, 3) metric -> (C,) distinct indices"""
    d = np.hypot(*(samples[None, :, :2] - poses[:, None, :2]).transpose(2, 0, 1))  # (C, S)
    d = np.where(np.isfinite(d), d, np.finfo(np.float64).max)
    taken = np.zeros(len(samples), bool)
    slots = np.empty(len(poses), np.int64)
    for i in range(len(poses)):
        slots[i] = int(np.argmin(np.where(taken, np.inf, d[i])))
        taken[slots[i]] = True
    return slots


@dataclass
class Answer:
    """A plan or replan answer with what sessions keep of it."""

    plan: PlanResult
    path_n: np.ndarray  # (N', 3) the returned path, normalized
    distance_to_goal: float  # meters along the returned path
    arrived: bool


def collides_metric(occ: OccupancyMap, paths: np.ndarray) -> np.ndarray:
    """Whether each metric path (B, N, 3), interpolated, touches an obstacle cell of the map.  # (B,)"""
    height, width = occ.grid.shape
    size = np.array([width, height]) * occ.resolution
    origin = np.array([occ.origin_x, occ.origin_y])
    uv = (paths[..., :2] - origin) / size * 2.0 - 1.0  # each axis to [-1, 1]: one cell = 2 / side
    return path_collides_raster(np.concatenate([uv, paths[..., 2:]], axis=-1), occ.grid)


class Answers:
    """The engine's answer-making: rules, modes, finishing the path; caches per map."""

    def __init__(self, limits):
        self.limits = limits  # EngineLimits: default_selection, direct_reach, cache sizes
        self.scan_models = ByteLRU(limits.scan_model_bytes, sizeof=lambda e: e.nbytes)
        self.clearances = ByteLRU(limits.clearance_bytes, sizeof=lambda e: e.nbytes)
        self.native_models = ByteLRU(limits.native_model_bytes, sizeof=lambda e: e.nbytes)

    def discard(self, map_id: str) -> None:
        """Forget a deleted map."""
        self.scan_models.discard(lambda key: key[0] == map_id)
        self.clearances.discard(lambda key: key == map_id)
        self.native_models.discard(lambda key: key == map_id)

    def selection(self, selection) -> str:
        """The request's rule; None (absent): the server's default."""
        rule = self.limits.default_selection if selection is None else selection
        if rule not in RULES:
            raise InvalidError(f"selection must be one of {list(RULES)} or null, got {selection!r}")
        return rule

    def scan_model(self, enc) -> ScanModel:
        """The raster's LIDAR measurement model (diffnav.scan_model), built once per raster."""
        key = (enc.key[2], enc.raster.shape)
        return self.scan_models.get_or_compute(key, lambda: ScanModel(enc.raster))

    @staticmethod
    def scan_points(scan_n: np.ndarray) -> ScanPoints:
        return ScanPoints.from_scan(np.where(scan_n >= NO_HIT_RANGE, np.inf, scan_n))

    def native(self, map_id: str, occ: OccupancyMap, enc, scan) -> NativeScan | None:
        """The posted map's own measurement model for this scan, when the map is finer than
        NATIVE_FACTOR times the model's pixel (real maps); None for maps the raster resolves."""
        if occ.resolution * NATIVE_FACTOR > enc.frame.range_to_metric(CELL):
            return None
        posted = self.native_models.get_or_compute(map_id, lambda: PostedModels.build(occ))
        ranges, angle_min, increment, range_max = scan_arrays(scan)
        angles = angle_min + increment * np.arange(len(ranges))  # (R,) relative to the heading
        few = None
        if len(ranges) > NATIVE_SEED_RAYS:
            pick = np.linspace(0, len(ranges) - 1, NATIVE_SEED_RAYS).round().astype(np.int64)
            few = metric_scan_points(ranges[pick], angles[pick], range_max)
        return NativeScan(posted, enc.frame, metric_scan_points(ranges, angles, range_max), few)

    def choose(self, enc, starts, usable, scan_n, selection: str, log_prior=None, native=None) -> Choice:
        """The rule's answer among the start poses.  # (B, 3), (B,) bool; log_prior (B,) or None

        With `native` (a real map), the scan rules answer from the map's own cells
        (NativeScan.choose: the samples seed a bounded search there); with a motion prior (a
        relocalizing session) they judge the samples there, the best NATIVE_REFINE refined
        first. "kde" stays the samples' own rule.
        """
        if native is None or selection == "kde":
            return choose(
                selection, starts, usable, self.scan_model(enc), self.scan_points(scan_n), log_prior
            )
        if log_prior is None and NATIVE_SEARCH:
            return native.choose(starts, usable)
        starts = native.prefine(starts, usable, NATIVE_REFINE)
        return choose(selection, starts, usable, native, native.points, log_prior)

    @staticmethod
    def modes(frame: MapFrame, modes: Modes) -> list[Mode]:
        """Modes in the map frame: poses to metric, position spreads scaled, heading spreads as they are."""
        poses = frame.to_metric(modes.poses).tolist()  # (K, 3)
        spreads = np.column_stack([frame.range_to_metric(modes.spreads[:, :2]), modes.spreads[:, 2]]).tolist()
        return [
            Mode(Pose(*pose), weight, Pose(*spread))
            for pose, weight, spread in zip(poses, modes.weights.tolist(), spreads, strict=True)
        ]

    @staticmethod
    def within(
        frame: MapFrame, poses_n: np.ndarray, goal_m: np.ndarray, tolerance: GoalTolerance
    ) -> np.ndarray:
        """Whether each pose is within the goal tolerance.  # (K, 3) normalized -> (K,) bool"""
        poses = frame.to_metric(poses_n)  # (K, 3)
        near = np.hypot(*(poses[:, :2] - goal_m[:2]).T) <= tolerance.xy
        if tolerance.theta is None:
            return near
        return near & (np.abs(wrap_angle(poses[:, 2] - goal_m[2])) <= tolerance.theta)

    def finish(
        self, occ, enc, path_n, goal_n, tolerance=None, goal_m=None, modes: Modes | None = None
    ) -> tuple[np.ndarray, bool, bool]:
        """The path a robot gets, whether it has arrived (sessions only, with a tolerance), and
        whether the path is the estimate and the goal.

        Within the tolerance: the estimate and the goal; arrived when at least ARRIVAL_CONFIDENCE
        of the start modes' weight lies within it too (a robot whose scan fits a pose far from the
        goal as well is not told it has arrived). Closer than direct_reach to the goal: the
        straight segment when it is free on the raster and on the map itself (the joint model
        never saw so short a path, and loops on it). Otherwise the model's path.
        # (N, 3) -> (N', 3), bool, bool
        """
        start = path_n[0]
        if tolerance is not None and self.within(enc.frame, start[None], goal_m, tolerance)[0]:
            there = modes.weights[self.within(enc.frame, modes.poses, goal_m, tolerance)].sum()
            return np.stack([start, goal_n]), bool(there >= ARRIVAL_CONFIDENCE), True
        if np.hypot(*(goal_n[:2] - start[:2])) <= self.limits.direct_reach:
            line = straight(start, goal_n, len(path_n))  # (N, 3)
            line[0] = start
            if (
                usable_paths(line[None], enc.raster)[0]
                and not collides_metric(occ, enc.frame.to_metric(line)[None])[0]
            ):
                return line, False, False
        return path_n, False, False

    def clearance(self, map_id: str, occ: OccupancyMap) -> ClearanceMap:
        """The map's distance transform at its own resolution (diffnav.footprint), built once per map."""
        return self.clearances.get_or_compute(map_id, lambda: ClearanceMap(occ))

    def blocked(self, map_id: str, occ: OccupancyMap, metric: np.ndarray, radius: float) -> bool:
        """Whether a metric path (N, 3) needs a repair: the exact check with a robot radius, else
        the raster check."""
        if radius > 0.0:
            return not self.clearance(map_id, occ).path_clear(metric, radius)
        return bool(collides_metric(occ, metric[None])[0])

    def unblocked(self, map_id, occ, metric, radius: float, last=None) -> tuple[np.ndarray, bool]:
        """A blocked metric path's replacement, and whether it is clear: what is left of the last
        answer `last` (N, 3) metric from the path's start when that is clear, else the path
        repaired; the path as it was when neither is.  # (N', 3) -> (N', 3), bool"""
        clearance = self.clearance(map_id, occ)
        if last is not None:
            kept = path_rest(last, metric[0], metric[-1])  # (N, 3)
            if clearance.path_clear(kept, radius):
                return kept, True
        repaired, free = repair_path(clearance, metric, radius)
        return (repaired, True) if free else (metric, False)

    def answer(
        self,
        m,
        map_id,
        occ,
        enc,
        path_n,
        goal_n,
        modes: Modes,
        tolerance=None,
        goal_m=None,
        radius=0.0,
        previous=None,
    ) -> Answer:
        """The metric answer to a plan or replan from its normalized path and start modes.

        The path is judged on the posted map at its own resolution: with a robot radius by the
        exact clearance check, else by the cheap raster check; a blocked path is repaired locally
        there (diffnav.path_repair.repair_path) and `collision_free` says whether that worked.

        `previous` (N, 3) normalized: a tracked session's last answer (same goal, same map). A
        blocked path is first replaced by what is left of it (diffnav.path_repair.path_rest) when
        that is exactly clear at the radius, as a classical planner keeps its plan: on a real map
        the model (a pixel of it 0.2-0.5 m) pulls every warm start back onto the posted cells, and
        a repair per replan was 60% of one. Not for the estimate and the goal (the arrival path).
        """
        path_n, arrived, final = self.finish(
            occ, enc, np.asarray(path_n, dtype=np.float64), goal_n, tolerance, goal_m, modes
        )
        metric = enc.frame.to_metric(path_n)  # (N', 3)
        free = True
        if self.blocked(map_id, occ, metric, radius):
            last = None if previous is None or final else enc.frame.to_metric(previous)  # (N, 3)
            metric, free = self.unblocked(map_id, occ, metric, radius, last)
            path_n = enc.frame.to_norm(metric) if free else path_n
        poses = [Pose(*p) for p in metric.tolist()]  # N' Poses, without a float() per number
        plan = PlanResult(
            poses,
            poses[0],
            free,
            None,
            m.ref,
            modes=self.modes(enc.frame, modes),
            confidence=modes.confidence,
        )
        return Answer(plan, path_n, float(arclength(metric)[-1]), arrived)

    @staticmethod
    def mode_path(paths, usable, choice: Choice, k: int = 0) -> np.ndarray:
        """Mode k's path: the shortest usable path from its best start (the answer's own for
        mode 0, re-anchored on the possibly refined start).  # (N, 3) normalized"""
        index = choice.index if k == 0 else choice.modes.best(choice.score, k)
        path = paths[shortest_agreeing(paths, usable, index)].astype(np.float64)
        return reanchor(path, choice.start) if k == 0 else path

    @staticmethod
    def horizon_path(path_n: np.ndarray, horizon: int) -> np.ndarray:
        """A returned path as the model's horizon of poses (an arrived answer has 2).  # (N, 3) float32"""
        if len(path_n) == horizon:
            return path_n.astype(np.float32)
        return straight(path_n[0], path_n[-1], horizon).astype(np.float32)
