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

import numpy as np
from scipy import ndimage

from diffnav.constants import CELL, RAY_ANGLES
from diffnav.maps import raster_occupied
from diffnav.scan_refine import kept_where_better, prior_term, refine_batch, refine_pose
from diffnav.se2 import wrap_angle

MAX_RANGE = 2.0 * np.sqrt(2.0)  # a miss must be free up to the map's diagonal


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
        self.step = step
        self.saturation = self.margin * step

    @property
    def nbytes(self) -> int:
        return self.values.nbytes

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distance at points.  # (..., 2) -> (...)"""
        points = np.asarray(points, dtype=np.float64)
        col = (points[..., 0] + 1.0) / self.step + self.margin - 0.5
        row = (points[..., 1] + 1.0) / self.step + self.margin - 0.5
        coords = np.stack([row.ravel(), col.ravel()])
        values = ndimage.map_coordinates(self.values, coords, order=1, mode="constant", cval=self.saturation)
        return values.reshape(points.shape[:-1])


@dataclass
class ScanPoints:
    """A scan as points in the robot frame: ray endpoints (hits) and points that must be free."""

    hit_angle: np.ndarray  # (Kh,) ray angles of the hits, relative to the heading
    hit_range: np.ndarray  # (Kh,)
    free_angle: np.ndarray  # (Kf,) angles of the free-space checks
    free_range: np.ndarray  # (Kf,) distances of the free-space checks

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
        keep = t[None, :] < stop[:, None]  # (R, T)
        return cls(
            angles[hit],
            scan[hit],
            np.broadcast_to(angles[:, None], keep.shape)[keep],
            np.broadcast_to(t[None, :], keep.shape)[keep],
        )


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
        d = self.field(endpoints(poses, points.hit_angle, points.hit_range))  # (S, Kh)
        hit = np.minimum(np.abs(d) / (cfg.hit_clip * CELL), 1.0) ** 2
        cost = hit.sum(axis=1) + cfg.start_weight * self.occupied(poses[:, :2])  # (S,)
        checked = np.arange(len(poses))
        if free_for is not None and free_for < len(poses):
            checked = np.argpartition(np.where(finite, cost, np.inf), free_for)[:free_for]  # (F,)
        free = self.occupied(endpoints(poses[checked], points.free_angle, points.free_range))  # (F, Kf)
        cost[checked] += cfg.free_weight * free.sum(axis=1)
        return np.where(finite, cost, np.inf)

    def refine_many(self, poses: np.ndarray, points: ScanPoints) -> tuple[np.ndarray, np.ndarray]:
        """Several poses refined at once (batched Levenberg-Marquardt on the same objective), each
        kept only where that lowers its whole cost and stays within refine_reach; and the costs.

        # (S, 3) -> (S, 3), (S,). For many poses at the price of one: the modes' peaks."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        cfg = self.config
        refined = refine_batch(
            self.field, poses, points.hit_angle, points.hit_range, cfg.hit_clip * CELL, cfg.refine_steps
        )
        return kept_where_better(lambda p: self.cost(p, points), poses, refined, cfg.refine_reach * CELL)

    def track(self, candidates: np.ndarray, prior, points: ScanPoints) -> tuple[np.ndarray, float]:
        """The MAP pose under the scan and a Gaussian prior (mean (3,), inv_sigma (3,): a session's
        odometry prediction): each candidate and its refinement under both (moved at most
        refine_reach), the one of lowest whole cost plus the prior's term; and its scan cost.
        # (C, 3) -> (3,), float"""
        candidates = np.asarray(candidates, dtype=np.float64).reshape(-1, 3)
        cfg = self.config
        refined = refine_batch(
            self.field,
            candidates,
            points.hit_angle,
            points.hit_range,
            cfg.hit_clip * CELL,
            cfg.track_steps,
            prior,
        )
        refined[:, 2] = wrap_angle(refined[:, 2])
        poses = np.concatenate([candidates, refined])  # (2C, 3)
        cost = self.cost(poses, points)  # (2C,)
        moved = np.hypot(*(refined[:, :2] - candidates[:, :2]).T)  # (C,)
        reach = np.concatenate([np.ones(len(candidates), bool), moved <= cfg.refine_reach * CELL])
        best = int(np.argmin(np.where(reach, cost + prior_term(poses, prior), np.inf)))
        return poses[best], float(cost[best])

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


def endpoints(poses: np.ndarray, angle: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """World points at `dist` along rays at `angle` from each pose's heading.  # (S, 3), (K,) -> (S, K, 2)

    By the angle-addition rule: S + K cosines and sines instead of S x K (the free-space checks
    are ~1,200 points a scan).
    """
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])  # (S, 1)
    u, v = dist * np.cos(angle), dist * np.sin(angle)  # (K,) the ray offsets in the robot frame
    return np.stack([poses[:, :1] + c * u - s * v, poses[:, 1:2] + s * u + c * v], axis=-1)
