"""The LIDAR measurement model on a metric map at its own resolution, and pose refinement on it.

The model raster (diffnav.scan_model) is 64 x 64: on a 30 m map a pixel is 0.47 m, too coarse
to say which of two poses a few centimeters apart a scan fits. Here the same terms are
computed on the posted grid, in meters:

- each ray endpoint costs min(|signed distance to the nearest obstacle cell| / hit_clip, 1)^2;
- points every free_step along each ray that must be free (before its hit, or up to range_max
  on a ray without a return) cost free_weight each when they land in an obstacle cell;
- a robot position in an obstacle cell costs start_weight.

The signed distance is diffnav.scan_model.LikelihoodField built on the map's own grid (one
field cell per map cell), with metric points mapped onto it: bilinear, negative inside
obstacles, saturating `margin_cells` beyond the map's edges. Refinement is diffnav.scan_refine's
robust least squares on that field, kept only where it lowers the whole cost.
"""

from dataclasses import dataclass

import numpy as np

from diffnav.constants import CELL
from diffnav.maps import OccupancyMap
from diffnav.scan_model import LikelihoodField, ScanPoints, endpoints
from diffnav.scan_refine import kept_where_better, refine_batch, refine_pose


@dataclass(frozen=True)
class MetricScanConfig:
    hit_clip: float = 0.15  # meters: an endpoint this far from an obstacle costs one missed ray
    free_step: float = 0.2  # meters between free-space checks along a ray
    free_margin: float = 0.15  # meters before a hit where the checks stop
    free_weight: float = 0.5  # cost of one check that lands in an obstacle cell
    start_weight: float = 64.0  # cost of a robot position in an obstacle cell
    margin_cells: int = 8  # the field saturates this many cells beyond the map's edges
    refine_steps: int = 12  # least-squares evaluations per refinement
    refine_reach: float = 1.0  # meters: a refinement that moves farther is rejected


class MetricField:
    """Signed distance (meters) to the obstacle cells of a metric map, bilinear between cell centers."""

    def __init__(self, occ_map: OccupancyMap, margin_cells: int = 8):
        self.field = LikelihoodField(occ_map.grid, upsample=1, margin_pixels=margin_cells)
        self.scale = occ_map.resolution / CELL  # meters per unit of the field's frame
        self.origin = np.array([occ_map.origin_x, occ_map.origin_y])  # (2,)

    @property
    def nbytes(self) -> int:
        return self.field.nbytes

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """# (..., 2) meters -> (...) meters"""
        return self.field((np.asarray(points, np.float64) - self.origin) / self.scale - 1.0) * self.scale


def metric_scan_points(
    ranges: np.ndarray, angles: np.ndarray, range_max: float, config: MetricScanConfig = MetricScanConfig()
) -> ScanPoints:
    """A metric scan (meters; inf, NaN or >= range_max = no return) as endpoints and free checks."""
    ranges = np.asarray(ranges, np.float64)
    angles = np.asarray(angles, np.float64)
    hit = np.isfinite(ranges) & (ranges < range_max)
    reach = range_max if np.isfinite(range_max) else 30.0  # how far a ray without a return is free
    stop = np.where(hit, ranges - config.free_margin, reach)  # (R,)
    t = np.arange(1, int(reach / config.free_step) + 1) * config.free_step  # (T,)
    ray, check = np.nonzero(t[None, :] < stop[:, None])  # (Kf,) each: ray by ray, nearest first
    return ScanPoints(angles[hit], ranges[hit], angles[ray], t[check])


class MetricScanModel:
    """The measurement model of one metric map (build once per map; the engine may cache it)."""

    def __init__(self, occ_map: OccupancyMap, config: MetricScanConfig = MetricScanConfig()):
        self.occ_map, self.config = occ_map, config
        self.field = MetricField(occ_map, config.margin_cells)

    @property
    def nbytes(self) -> int:
        return self.field.nbytes

    def occupied(self, points: np.ndarray) -> np.ndarray:
        """Whether points fall in an obstacle cell (outside the map is free).  # (..., 2) -> (...)"""
        m = self.occ_map
        col = np.floor((points[..., 0] - m.origin_x) / m.resolution).astype(np.int64)
        row = np.floor((points[..., 1] - m.origin_y) / m.resolution).astype(np.int64)
        inside = (col >= 0) & (col < m.width) & (row >= 0) & (row < m.height)
        return m.grid.ravel().take(row * m.width + col, mode="clip") & inside

    def cost(self, poses: np.ndarray, points: ScanPoints) -> np.ndarray:
        """The scan's cost at each metric pose, in units of one missed ray.  # (S, 3) -> (S,)"""
        poses = np.asarray(poses, np.float64).reshape(-1, 3)
        cfg = self.config
        finite = np.isfinite(poses).all(axis=1)
        poses = np.where(finite[:, None], poses, 0.0)
        d = self.field(endpoints(poses, points.hit_rays))  # (S, Kh)
        hit = np.minimum(np.abs(d) / cfg.hit_clip, 1.0) ** 2
        free = self.occupied(endpoints(poses, points.free_rays))  # (S, Kf)
        cost = (
            hit.sum(axis=1)
            + cfg.free_weight * free.sum(axis=1)
            + cfg.start_weight * self.occupied(poses[:, :2])
        )
        return np.where(finite, cost, np.inf)

    def refine(
        self, poses: np.ndarray, points: ScanPoints, batched: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each pose refined on the field, kept where that lowers its whole cost and moves it at
        most refine_reach; the poses and their costs.  # (S, 3) -> (S, 3), (S,)

        `batched`: all poses at once by `refine_batch`; else one at a time by scan_refine's scipy
        least squares (the same soft-L1 objective).
        """
        poses = np.asarray(poses, np.float64).reshape(-1, 3)
        cfg = self.config
        if batched:
            refined = refine_batch(self.field, poses, points.hit_rays, cfg.hit_clip, cfg.refine_steps)
        else:
            refined = np.array(
                [
                    refine_pose(
                        self.field, p, points.hit_angle, points.hit_range, cfg.hit_clip, cfg.refine_steps
                    )
                    for p in poses
                ]
            ).reshape(-1, 3)
        return kept_where_better(lambda p: self.cost(p, points), poses, refined, cfg.refine_reach)

    def best_refined(self, proposals: np.ndarray, points: ScanPoints, k: int) -> tuple[np.ndarray, float]:
        """The k proposals of lowest cost, refined; the best of them and its cost.  # (S, 3) -> (3,), float"""
        costs = self.cost(proposals, points)
        top = np.argsort(costs)[:k]
        refined, refined_costs = self.refine(proposals[top], points)
        best = int(np.argmin(refined_costs))
        return refined[best], float(refined_costs[best])
