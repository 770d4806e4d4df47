"""The LIDAR measurement model: how badly a scan fits a pose on a raster (a cost, 0 = perfect).

Two users: the classical baseline's scan matcher searches this cost over every pose
(diffnav_eval.classical), and sample selection ("scan", diffnav.diffusion.selection)
scores the diffusion model's samples with it, so that the answer is the sample the
sensor agrees with rather than the densest cluster. The terms are the usual likelihood
field model (Thrun et al., Probabilistic Robotics, 6.4) plus free space:

- each ray endpoint costs min(|signed distance to the nearest obstacle| / hit_clip, 1)^2;
- points along each ray that must be free (before its hit, or all along a miss) cost
  free_weight each when they land in an occupied cell;
- a robot position inside an occupied cell costs start_weight (rules the pose out).

All positions are normalized (docs/DESIGN.md); ranges are normalized too, inf = no hit.
"""

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import ndimage

from diffnav.constants import CELL, RAY_ANGLES
from diffnav.maps import raster_occupied
from diffnav.scan_refine import kept_where_better, prior_term, refine_batch, refine_pose
from diffnav.se2 import wrap_angle

MAX_RANGE = 2.0 * np.sqrt(2.0)  # a miss must be free up to the map's diagonal
GATHER_POINTS = 1024  # LikelihoodField lookups of at least this many points gather by hand


@dataclass(frozen=True)
class ScanModelConfig:
    field_upsample: int = 4  # distance-field cells per map pixel (sub-pixel accuracy)
    hit_clip: float = 2.0  # pixels: an endpoint farther than this from an obstacle costs one full miss
    free_step: float = 3.0  # pixels between free-space checks along each ray
    free_margin: float = 1.5  # pixels before a hit where free-space checks stop
    free_weight: float = 0.5  # cost of one free-space check that lands in an obstacle
    start_weight: float = 64.0  # cost of a robot position inside an obstacle
    refine_steps: int = 5  # least-squares evaluations of a refinement (diffnav.scan_refine)
    refine_reach: float = 2.0  # pixels: a refinement that moves the position farther is rejected
    # A mode's peak (refine_many): its steps (4 reach the basin as well as 5 on held-out scenes),
    # and its reach in pixels, farther, as peaks that coincide merge (diffnav.diffusion.posterior),
    # so that a leader on a corridor's cost plateau reaches its basin.
    peak_steps: int = 4
    peak_reach: float = 4.0
    track_steps: int = 2  # least-squares steps of `track` (a session's start, once per replan: ~0.15 ms each)


class LikelihoodField:
    """Signed distance to the raster's obstacles on a fine grid, sampled bilinearly.

    Values are normalized units, negative inside obstacles; outside the map (free space)
    the field is computed on a margin and saturates beyond it. Stored as float32: the
    engine caches one per map.
    """

    def __init__(self, occ: np.ndarray, upsample: int, margin_pixels: int = 4):
        occ = np.asarray(occ, dtype=bool)
        self.margin = margin_pixels * upsample
        fine = np.kron(occ, np.ones((upsample, upsample), dtype=bool))
        fine = np.pad(fine, self.margin, constant_values=False)
        step = CELL / upsample
        # Distance between fine-cell centers, less half a fine cell: the distance to the cell edge.
        outside = ndimage.distance_transform_edt(~fine, sampling=step) - step / 2
        inside = ndimage.distance_transform_edt(fine, sampling=step) - step / 2
        values = np.where(fine, -np.maximum(inside, 0.0), np.maximum(outside, 0.0))  # (F, F)
        self.values = values.astype(np.float32)
        self._flat = self.values.ravel()  # (F * F,) for the gathers
        self.step = step
        self.saturation = self.margin * step

    @property
    def nbytes(self) -> int:
        return self.values.nbytes

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distance at points, bilinear between fine-cell centers; the saturation value
        beyond the outermost centers (scipy's map_coordinates, order 1, mode "constant").
        # (..., 2) -> (...)

        From GATHER_POINTS points on, by four gathers: twice as fast on a localize's ~18k
        endpoints (0.35 vs 0.78 ms), while scipy's lower fixed cost wins on a replan's few dozen
        (0.025 vs 0.04 ms)."""
        points = np.asarray(points, dtype=np.float64)
        coords = (points[..., ::-1] + 1.0) / self.step + (self.margin - 0.5)  # (..., 2) row, col
        row, col = coords[..., 0], coords[..., 1]
        if col.size < GATHER_POINTS:
            flat = coords.reshape(-1, 2).T  # (2, P)
            values = ndimage.map_coordinates(
                self.values, flat, np.float64, order=1, mode="constant", cval=self.saturation
            )
            return values.reshape(col.shape)
        rows, cols = self.values.shape
        inside = (col >= 0.0) & (col <= cols - 1) & (row >= 0.0) & (row <= rows - 1)
        c0 = np.clip(col, 0, cols - 2).astype(np.int64)  # the lower corner; on the last center: its cell
        r0 = np.clip(row, 0, rows - 2).astype(np.int64)
        fc, fr = col - c0, row - r0
        flat, i = self._flat, r0 * cols + c0
        v00, v01 = flat.take(i, mode="clip"), flat.take(i + 1, mode="clip")  # clip: NaN points
        v10, v11 = flat.take(i + cols, mode="clip"), flat.take(i + cols + 1, mode="clip")
        lower = v00 + fc * (v01 - v00)
        upper = v10 + fc * (v11 - v10)
        return np.where(inside, lower + fr * (upper - lower), self.saturation)


@dataclass
class ScanPoints:
    """A scan as points in the robot frame: ray endpoints (hits) and points that must be free."""

    hit_angle: np.ndarray  # (Kh,) ray angles of the hits, relative to the heading
    hit_range: np.ndarray  # (Kh,)
    free_angle: np.ndarray  # (Kf,) angles of the free-space checks
    free_range: np.ndarray  # (Kf,) distances of the free-space checks
    # Several scans stacked (`stacked`): every array is (S, K), one row per pose, and these say
    # which entries are rays (False: padding to the longest row). None: one scan for every pose.
    hit_mask: np.ndarray | None = None  # (S, Kh)
    free_mask: np.ndarray | None = None  # (S, Kf)

    @cached_property
    def hit_rays(self) -> np.ndarray:
        """The hits as offsets from the robot, range * e^(i angle) (complex, (Kh,) or (S, Kh)): a
        pose's heading rotates them by one complex multiply (`endpoints`), once a scan's sines."""
        return self.hit_range * np.exp(1j * self.hit_angle)

    @cached_property
    def free_rays(self) -> np.ndarray:
        """The free-space checks as offsets from the robot, as `hit_rays`.  # (Kf,) or (S, Kf) complex"""
        return self.free_range * np.exp(1j * self.free_angle)

    @classmethod
    def stacked(cls, scans: list["ScanPoints"], repeats: int = 1) -> "ScanPoints":
        """One row per pose for several scans (each repeated `repeats` times: its poses in a row),
        padded to the longest, so that one vectorized pass scores the poses of several robots.
        One scan is every pose's already (no padding, no masks: a lone replan's case)."""
        if len(scans) == 1:
            return scans[0]

        def padded(angles: list[np.ndarray], ranges: list[np.ndarray]):  # -> (S, K) angles, ranges, mask
            lengths = np.array([len(a) for a in angles])
            mask = np.arange(lengths.max())[None, :] < lengths[:, None]
            out = np.zeros((2, *mask.shape))
            out[0][mask], out[1][mask] = np.concatenate(angles), np.concatenate(ranges)
            return (*np.repeat(out, repeats, axis=1), np.repeat(mask, repeats, axis=0))

        hit_angle, hit_range, hit_mask = padded([s.hit_angle for s in scans], [s.hit_range for s in scans])
        free_angle, free_range, free_mask = padded(
            [s.free_angle for s in scans], [s.free_range for s in scans]
        )
        return cls(hit_angle, hit_range, free_angle, free_range, hit_mask, free_mask)

    def rows(self, index: np.ndarray | slice) -> "ScanPoints":
        """The rows of these poses (stacked scans); one scan is every pose's.  # (F,) -> ScanPoints"""
        if self.hit_mask is None:
            return self
        return ScanPoints(
            *(a[index] for a in (self.hit_angle, self.hit_range, self.free_angle, self.free_range)),
            self.hit_mask[index],
            self.free_mask[index],
        )

    @classmethod
    def from_scan(
        cls, scan: np.ndarray, angles: np.ndarray | None = None, config: ScanModelConfig = ScanModelConfig()
    ) -> "ScanPoints":
        """Split rays into endpoints and free-space checks (before a hit, or all along a miss)."""
        scan = np.asarray(scan, dtype=np.float64)
        angles = np.asarray(RAY_ANGLES if angles is None else angles, dtype=np.float64)
        if scan.ndim != 1 or scan.shape != angles.shape:
            raise ValueError(f"scan must be (R,) matching {angles.shape[0]} ray angles, got {scan.shape}")
        if np.isnan(scan).any() or (scan < 0).any():
            raise ValueError("scan ranges must be >= 0 (inf for no hit), not NaN")
        hit = np.isfinite(scan)
        step, margin = config.free_step * CELL, config.free_margin * CELL
        stop = np.where(hit, scan - margin, MAX_RANGE)  # (R,)
        t = np.arange(1, int(MAX_RANGE / step) + 1) * step  # (T,) every check distance any ray can have
        ray, check = np.nonzero(t[None, :] < stop[:, None])  # (Kf,) each: ray by ray, nearest first
        return cls(angles[hit], scan[hit], angles[ray], t[check])


class ScanModel:
    """The measurement model of one raster (build once per map, score many poses and scans)."""

    def __init__(self, occ: np.ndarray, config: ScanModelConfig = ScanModelConfig()):
        occ = np.asarray(occ, dtype=bool)
        if occ.ndim != 2 or occ.shape[0] != occ.shape[1]:
            raise ValueError(f"occ must be a square (H, W) raster, got shape {occ.shape}")
        self.occ, self.size, self.config = occ, occ.shape[0], config
        self.field = LikelihoodField(occ, config.field_upsample)

    @property
    def nbytes(self) -> int:
        return self.occ.nbytes + self.field.nbytes

    def occupied(self, points: np.ndarray) -> np.ndarray:
        """Whether points fall in an occupied map cell (outside the map is free).  # (..., 2) -> (...)"""
        return raster_occupied(self.occ, points)

    def cost(self, poses: np.ndarray, points: ScanPoints, free_for: int | None = None) -> np.ndarray:
        """The cost of the scan at each pose, in units of one missed ray.  # (S, 3) -> (S,)

        The free-space checks (~20 per ray) are most of the work: with `free_for`, only the poses of
        the `free_for` lowest endpoint-and-start costs get them, the others keep that lower bound.
        A pose whose bound exceeds the best full cost cannot be the best, and under the posterior's
        temperature the far-off bounds weigh nothing either way.
        """
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise ValueError(f"poses must have shape (S, 3), got {poses.shape}")
        cfg = self.config
        finite = np.isfinite(poses).all(axis=1)  # (S,)
        poses = np.where(finite[:, None], poses, 0.0)
        d = self.field(endpoints(poses, points.hit_rays))  # (S, Kh)
        hit = np.minimum(np.abs(d) / (cfg.hit_clip * CELL), 1.0) ** 2
        if points.hit_mask is not None:
            hit = hit * points.hit_mask
        cost = hit.sum(axis=1) + cfg.start_weight * self.occupied(poses[:, :2])  # (S,)
        checked = slice(None)
        if free_for is not None and free_for < len(poses):
            checked = np.argpartition(np.where(finite, cost, np.inf), free_for)[:free_for]  # (F,)
        mine = points.rows(checked)
        free = self.occupied(endpoints(poses[checked], mine.free_rays))  # (F, Kf)
        if mine.free_mask is not None:
            free &= mine.free_mask
        cost[checked] += cfg.free_weight * free.sum(axis=1)
        return np.where(finite, cost, np.inf)

    def refine_many(self, poses: np.ndarray, points: ScanPoints) -> tuple[np.ndarray, np.ndarray]:
        """Several poses refined at once (batched Levenberg-Marquardt on the same objective), each
        kept only where that lowers its whole cost and stays within peak_reach; and the costs.

        # (S, 3) -> (S, 3), (S,). For many poses at the price of one: the modes' peaks."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        cfg = self.config
        refined = refine_batch(self.field, poses, points.hit_rays, cfg.hit_clip * CELL, cfg.peak_steps)
        return kept_where_better(lambda p: self.cost(p, points), poses, refined, cfg.peak_reach * CELL)

    def track(self, candidates: np.ndarray, prior, points: list[ScanPoints]) -> tuple[np.ndarray, np.ndarray]:
        """Each robot's MAP pose under its scan and a Gaussian prior (its odometry prediction):
        each of its candidates and their refinements under both (moved at most refine_reach), the
        one of lowest whole cost plus the prior's term; and its scan cost. Several robots on this
        map at once (their scans stacked, ScanPoints.stacked): a group of replans pays the
        vectorized steps once, not once per robot.
        # (G, C, 3), (mean (G, 3), inv_sigma (G, 3)), G scans -> (G, 3), (G,)"""
        candidates = np.asarray(candidates, dtype=np.float64)
        count, per = candidates.shape[:2]
        cfg = self.config
        stacked = ScanPoints.stacked(points, 2 * per)  # (G * 2C) rows: a robot's candidates, then refined
        first = (np.arange(count)[:, None] * 2 * per + np.arange(per)).ravel()  # (G * C,) candidates' rows
        both = tuple(np.repeat(np.asarray(a, np.float64), 2 * per, axis=0) for a in prior)  # (G * 2C, 3) each
        mine = stacked.rows(first)
        refined = refine_batch(
            self.field,
            candidates.reshape(-1, 3),
            mine.hit_rays,
            cfg.hit_clip * CELL,
            cfg.track_steps,
            tuple(a[first] for a in both),
            mine.hit_mask,
        ).reshape(count, per, 3)
        refined[..., 2] = wrap_angle(refined[..., 2])
        poses = np.concatenate([candidates, refined], axis=1)  # (G, 2C, 3)
        flat = poses.reshape(-1, 3)
        cost = self.cost(flat, stacked).reshape(count, 2 * per)  # (G, 2C)
        score = cost + prior_term(flat, both).reshape(count, 2 * per)
        step = refined[..., :2] - candidates[..., :2]  # (G, C, 2)
        moved = np.hypot(step[..., 0], step[..., 1])  # (G, C)
        reach = np.concatenate([np.ones((count, per), bool), moved <= cfg.refine_reach * CELL], axis=1)
        best = np.argmin(np.where(reach, score, np.inf), axis=1)  # (G,)
        robots = np.arange(count)
        return poses[robots, best], cost[robots, best]

    def refine(self, pose: np.ndarray, points: ScanPoints) -> tuple[np.ndarray, float]:
        """`pose` refined on the likelihood field, kept only when that lowers its whole cost
        (free space included) and stays within refine_reach; and the cost.  # (3,) -> (3,), float"""
        pose = np.asarray(pose, dtype=np.float64)
        cfg = self.config
        refined = refine_pose(
            self.field, pose, points.hit_angle, points.hit_range, cfg.hit_clip * CELL, cfg.refine_steps
        )
        kept, cost = kept_where_better(
            lambda p: self.cost(p, points), pose[None], refined[None], cfg.refine_reach * CELL
        )
        return kept[0], float(cost[0])


def scan_costs(occupancy: np.ndarray, scans: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Each scene's scan cost at its start poses, one measurement model per raster.

    # (M, H, W), (M, R) normalized with inf = no hit, (M, S, 3) -> (M, S)
    """
    return np.stack(
        [
            ScanModel(occ).cost(poses, ScanPoints.from_scan(scan))
            for occ, scan, poses in zip(occupancy, scans, starts, strict=True)
        ]
    )


def endpoints(poses: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """World points of rays (complex offsets in the robot frame, ScanPoints.hit_rays /
    free_rays) from each pose: the heading rotates them, e^(i phi) * ray, and the position moves
    them.  # (S, 3), (K,) or (S, K) (stacked scans: each pose its own rays) -> (S, K, 2)

    No sines per ray and pose (the free-space checks are ~1,000 points a scan), and the result is
    the complex points viewed as (x, y) pairs."""
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    points = poses[:, :2].view(np.complex128) + np.exp(1j * poses[:, 2:3]) * rays  # (S, K)
    return points[..., None].view(np.float64)
