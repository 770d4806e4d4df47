"""The classical baseline: global localization by correlative scan matching, then the expert planner.

This is the pipeline a robotics user would otherwise run. The scan is scored against a
likelihood field (distance to the nearest obstacle, from the map's Euclidean distance
transform) with a free-space penalty for rays that would cross an obstacle; the score is
searched over (x, y, heading) by branch and bound on a translation grid, like Cartographer's
correlative matcher (Hess et al., 2016): min-pooled copies of the cost fields give lower
bounds for whole blocks of translations, so most of the grid is never scored. The best
candidates are refined by `scipy.optimize.least_squares` on the continuous field.
"""

import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, optimize

from diffnav.constants import CELL, RAY_ANGLES
from diffnav.se2 import wrap_angle


@dataclass(frozen=True)
class MatcherConfig:
    search_upsample: int = 2  # translation grid cells per map pixel (grid step = CELL / search_upsample)
    num_headings: int = 128  # heading grid over the full circle
    levels: int = 5  # branch-and-bound levels: the coarsest block spans 2**levels grid cells per axis
    field_upsample: int = 4  # distance-field cells per map pixel (sub-pixel accuracy for refinement)
    hit_clip: float = 2.0  # pixels: an endpoint farther than this from an obstacle costs one full miss
    free_step: float = 3.0  # pixels between free-space checks along each ray
    free_margin: float = 1.5  # pixels before a hit where free-space checks stop
    free_weight: float = 0.5  # cost of one free-space check that lands in an obstacle
    start_weight: float = 64.0  # cost of a robot position inside an obstacle (rules it out)
    keep_margin: float = 2.0  # leaves within this cost of the best are kept as candidates
    num_refine: int = 6  # distinct candidates refined by least squares


@dataclass
class MatchResult:
    pose: np.ndarray  # (3,) best refined pose
    cost: float  # its cost, in units of one missed ray
    candidates: np.ndarray  # (C, 3) refined candidates, best first
    candidate_costs: np.ndarray  # (C,)
    nodes_scored: int  # search nodes scored at all levels (exhaustive search scores every leaf)
    seconds: float


class LikelihoodField:
    """Signed distance to the raster's obstacles on a fine grid, sampled bilinearly.

    Values are normalized units, negative inside obstacles; outside the map (free space)
    the field is computed on a margin and saturates beyond it.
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
        self.values = np.where(fine, -np.maximum(inside, 0.0), np.maximum(outside, 0.0))  # (F, F)
        self.step = step
        self.saturation = self.margin * step

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distance at points.  # (..., 2) -> (...)"""
        points = np.asarray(points, dtype=np.float64)
        col = (points[..., 0] + 1.0) / self.step + self.margin - 0.5
        row = (points[..., 1] + 1.0) / self.step + self.margin - 0.5
        coords = np.stack([row.ravel(), col.ravel()])
        values = ndimage.map_coordinates(self.values, coords, order=1, mode="constant", cval=self.saturation)
        return values.reshape(points.shape[:-1])


@dataclass
class _ScanPoints:
    """The scan as points in the robot frame: ray endpoints (hits) and free-space checks."""

    hit_angle: np.ndarray  # (Kh,) ray angles of the hits, relative to the heading
    hit_range: np.ndarray  # (Kh,)
    free_angle: np.ndarray  # (Kf,) angles of the free-space checks
    free_range: np.ndarray  # (Kf,) distances of the free-space checks


def _scan_points(scan: np.ndarray, angles: np.ndarray, config: MatcherConfig) -> _ScanPoints:
    """Split rays into endpoints and points that must be free (before a hit, or all along a miss)."""
    hit = np.isfinite(scan)
    free_angle, free_range = [], []
    step, margin = config.free_step * CELL, config.free_margin * CELL
    for angle, r in zip(angles, scan, strict=True):
        stop = r - margin if np.isfinite(r) else 2.0 * np.sqrt(2.0)
        t = np.arange(step, stop, step)
        free_angle.append(np.full(t.shape, angle))
        free_range.append(t)
    return _ScanPoints(angles[hit], scan[hit], np.concatenate(free_angle), np.concatenate(free_range))


def _pool_min(field: np.ndarray, levels: int) -> list[np.ndarray]:
    """field_h[i, j] = min of field over the block [i, i + 2^h) x [j, j + 2^h), h = 0..levels."""
    pooled = [field]
    for h in range(levels):
        b = 2**h
        cur = pooled[-1].copy()
        np.minimum(cur[:-b], cur[b:], out=cur[:-b])  # row i only reads rows >= i: in place is safe
        np.minimum(cur[:, :-b], cur[:, b:], out=cur[:, :-b])
        pooled.append(cur)
    return pooled


class ScanMatcher:
    """Global localization of one scan on one raster (build once per map, match many scans)."""

    def __init__(self, occ: np.ndarray, config: MatcherConfig | None = None):
        self.config = config = config or MatcherConfig()
        occ = np.asarray(occ, dtype=bool)
        if occ.ndim != 2 or occ.shape[0] != occ.shape[1]:
            raise ValueError(f"occ must be a square (H, W) raster, got shape {occ.shape}")
        self.occ = occ
        self.size = occ.shape[0]
        self.field = LikelihoodField(occ, config.field_upsample)
        self.grid = self.size * config.search_upsample  # translation grid cells per axis
        self.grid_step = 2.0 / self.grid
        # Fields on an index grid padded so that every endpoint of every node can be looked up.
        self.pad = int(np.ceil(2.0 * np.sqrt(2.0) / self.grid_step)) + 2**config.levels + 2
        n = self.grid + 2 * self.pad
        centers = -1.0 + (np.arange(n) - self.pad + 0.5) * self.grid_step  # (n,)
        ys, xs = np.meshgrid(centers, centers, indexing="ij")
        points = np.stack([xs, ys], axis=-1)  # (n, n, 2)
        clip = config.hit_clip * CELL
        hit_cost = (np.minimum(np.abs(self.field(points)) / clip, 1.0) ** 2).astype(np.float32)  # (n, n)
        occupied = self._occupied(points).astype(np.float32)  # (n, n)
        self.hit_levels = [f.ravel() for f in _pool_min(hit_cost, config.levels)]
        self.occ_levels = [f.ravel() for f in _pool_min(occupied, config.levels)]
        self.headings = wrap_angle(2.0 * np.pi * np.arange(config.num_headings) / config.num_headings)

    def _occupied(self, points: np.ndarray) -> np.ndarray:
        """Whether points fall in an occupied map cell (outside the map is free).  # (..., 2) -> (...)"""
        j = np.floor((points[..., 0] + 1.0) / CELL).astype(np.int64)
        i = np.floor((points[..., 1] + 1.0) / CELL).astype(np.int64)
        inside = (i >= 0) & (i < self.size) & (j >= 0) & (j < self.size)
        return inside & self.occ[np.clip(i, 0, self.size - 1), np.clip(j, 0, self.size - 1)]

    def match(
        self, scan: np.ndarray, angles: np.ndarray | None = None, exhaustive: bool = False
    ) -> MatchResult:
        """Best pose for `scan` (normalized ranges, inf = no hit), rays at `angles` from the heading.

        `exhaustive` scores every grid pose instead of branch and bound (same optimum, slower:
        kept as the reference the search is checked and timed against).
        """
        t0 = time.perf_counter()
        scan = np.asarray(scan, dtype=np.float64)
        angles = np.asarray(RAY_ANGLES if angles is None else angles, dtype=np.float64)
        if scan.ndim != 1 or scan.shape != angles.shape:
            raise ValueError(f"scan must be (R,) matching {angles.shape[0]} ray angles, got {scan.shape}")
        if np.isnan(scan).any() or (scan < 0).any():
            raise ValueError("scan ranges must be >= 0 (inf for no hit), not NaN")
        pts = _scan_points(scan, angles, self.config)
        if pts.hit_range.size == 0:
            raise ValueError("scan has no hits: nothing to match against the map")
        search = self._exhaustive if exhaustive else self._branch_and_bound
        leaves, leaf_costs, scored = search(self._offsets(pts))
        seeds = self._distinct(leaves, leaf_costs)
        refined = np.array([self._refine(s, pts) for s in seeds])  # (C, 3)
        costs = np.array([self._cost(p, pts) for p in refined])  # (C,)
        order = np.argsort(costs)
        return MatchResult(
            refined[order[0]],
            float(costs[order[0]]),
            refined[order],
            costs[order],
            scored,
            time.perf_counter() - t0,
        )

    def _offsets(self, pts: _ScanPoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Scan points rotated by every grid heading, rounded to the translation grid, as flat offsets.

        Returns hit offsets (Hd, Kh), free-space offsets (Hd, Kf + 1) (the last is the robot
        position) and the free-space weights (Kf + 1,), all into the padded fields' flat index.
        """
        cfg = self.config
        n = self.grid + 2 * self.pad

        def flat(angle, dist):
            theta = self.headings[:, None] + angle[None]  # (Hd, K)
            ox = np.rint(dist * np.cos(theta) / self.grid_step).astype(np.int64)
            oy = np.rint(dist * np.sin(theta) / self.grid_step).astype(np.int64)
            return (oy * n + ox).astype(np.int32)  # the fields have < 2^31 cells; int32 halves the traffic

        free_angle = np.concatenate([pts.free_angle, [0.0]])
        free_range = np.concatenate([pts.free_range, [0.0]])
        weights = np.full(free_range.shape, cfg.free_weight, dtype=np.float32)
        weights[-1] = cfg.start_weight
        return flat(pts.hit_angle, pts.hit_range), flat(free_angle, free_range), weights

    def _score(self, level: int, nodes: np.ndarray, offsets) -> np.ndarray:
        """Lower bound of the cost over each node's block (exact at level 0).  nodes: (n, 3) hd, ix, iy"""
        hit_off, free_off, free_w = offsets
        hit_field, occ_field = self.hit_levels[level], self.occ_levels[level]
        n = self.grid + 2 * self.pad
        base = ((nodes[:, 2] + self.pad) * n + nodes[:, 1] + self.pad).astype(np.int32)  # (c,)
        out = np.empty(len(nodes))
        chunk = max(1, 1_000_000 // (hit_off.shape[1] + free_off.shape[1]))
        for s in range(0, len(nodes), chunk):
            hd, b = nodes[s : s + chunk, 0], base[s : s + chunk, None]
            hits = hit_field.take(b + hit_off[hd]).sum(axis=1)  # (c,)
            free = occ_field.take(b + free_off[hd]) @ free_w  # (c,)
            out[s : s + chunk] = hits + free
        return out

    def _children(self, nodes: np.ndarray, levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Split each block of side 2^level into its four sub-blocks.  # (n, 3) -> (4n, 3)"""
        b = 2 ** (levels - 1)  # (n,)
        shifts = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 1], [0, 1, 1]])  # (4, 3)
        children = nodes[:, None, :] + shifts[None] * b[:, None, None]  # (n, 4, 3)
        return children.reshape(-1, 3), np.repeat(levels - 1, 4)

    def _branch_and_bound(self, offsets) -> tuple[np.ndarray, np.ndarray, int]:
        """Best-first branch and bound in batches; returns every leaf within keep_margin of the optimum.

        The open set is kept as arrays; each round expands the `batch` nodes of lowest bound, so
        the first leaves (and with them a tight incumbent) are found after `levels` rounds.
        """
        cfg, batch = self.config, 64
        top = 2**cfg.levels
        starts = np.arange(0, self.grid, top)
        hd, ix, iy = np.meshgrid(np.arange(cfg.num_headings), starts, starts, indexing="ij")
        nodes = np.stack([hd.ravel(), ix.ravel(), iy.ravel()], axis=1)  # (n, 3)
        levels = np.full(len(nodes), cfg.levels)
        bounds = self._score(cfg.levels, nodes, offsets)
        scored = len(nodes)
        leaves, leaf_costs = [], []
        best = np.inf
        while len(nodes):
            keep = bounds <= best + cfg.keep_margin
            nodes, levels, bounds = nodes[keep], levels[keep], bounds[keep]
            if not len(nodes):
                break
            pick = np.argpartition(bounds, batch)[:batch] if len(nodes) > batch else np.arange(len(nodes))
            rest = np.ones(len(nodes), bool)
            rest[pick] = False
            is_leaf = levels[pick] == 0
            if is_leaf.any():
                leaves.append(nodes[pick[is_leaf]])
                leaf_costs.append(bounds[pick[is_leaf]])
                best = min(best, leaf_costs[-1].min())
            inner = pick[~is_leaf]
            children, child_levels = self._children(nodes[inner], levels[inner])
            child_bounds = np.empty(len(children))
            for level in np.unique(child_levels):
                at = child_levels == level
                child_bounds[at] = self._score(int(level), children[at], offsets)
            scored += len(children)
            nodes = np.concatenate([nodes[rest], children])
            levels = np.concatenate([levels[rest], child_levels])
            bounds = np.concatenate([bounds[rest], child_bounds])
        leaves, leaf_costs = np.concatenate(leaves), np.concatenate(leaf_costs)
        keep = leaf_costs <= best + cfg.keep_margin
        return leaves[keep], leaf_costs[keep], scored

    def _exhaustive(self, offsets) -> tuple[np.ndarray, np.ndarray, int]:
        """Score every (heading, x, y) of the grid; returns the leaves within keep_margin of the best."""
        cells = np.arange(self.grid)
        hd, ix, iy = np.meshgrid(np.arange(self.config.num_headings), cells, cells, indexing="ij")
        nodes = np.stack([hd.ravel(), ix.ravel(), iy.ravel()], axis=1)  # (Hd * G * G, 3)
        costs = self._score(0, nodes, offsets)
        keep = costs <= costs.min() + self.config.keep_margin
        return nodes[keep], costs[keep], len(nodes)

    def _distinct(self, leaves: np.ndarray, costs: np.ndarray) -> np.ndarray:
        """Up to num_refine leaf poses, best first, at least two pixels or two heading steps apart."""
        order = np.argsort(costs)
        poses = np.stack(
            [
                -1.0 + (leaves[order, 1] + 0.5) * self.grid_step,
                -1.0 + (leaves[order, 2] + 0.5) * self.grid_step,
                self.headings[leaves[order, 0]],
            ],
            axis=1,
        )  # (L, 3)
        chosen: list[np.ndarray] = []
        heading_step = 2.0 * np.pi / self.config.num_headings
        for pose in poses:
            if all(
                np.hypot(*(pose[:2] - c[:2])) > 2 * CELL or abs(wrap_angle(pose[2] - c[2])) > 2 * heading_step
                for c in chosen
            ):
                chosen.append(pose)
                if len(chosen) == self.config.num_refine:
                    break
        return np.array(chosen)

    def _endpoints(self, pose: np.ndarray, angle: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """World points at `dist` along rays `angle` from `pose`.  # (K, 2)"""
        theta = pose[2] + angle
        return np.stack([pose[0] + dist * np.cos(theta), pose[1] + dist * np.sin(theta)], axis=-1)

    def _refine(self, seed: np.ndarray, pts: _ScanPoints) -> np.ndarray:
        """Least-squares fit of the endpoints to the signed distance field, robust to outlier rays."""
        clip = self.config.hit_clip * CELL

        def residuals(p):
            return self.field(self._endpoints(p, pts.hit_angle, pts.hit_range)) / clip

        fit = optimize.least_squares(
            residuals, seed, loss="soft_l1", f_scale=0.5, diff_step=1e-3, max_nfev=50, x_scale=[1, 1, 1]
        )
        return np.array([fit.x[0], fit.x[1], wrap_angle(fit.x[2])])

    def _cost(self, pose: np.ndarray, pts: _ScanPoints) -> float:
        """The search cost at a continuous pose (same terms as the grid score)."""
        cfg = self.config
        clip = cfg.hit_clip * CELL
        d = self.field(self._endpoints(pose, pts.hit_angle, pts.hit_range))
        hit = np.minimum(np.abs(d) / clip, 1.0) ** 2
        free = self._occupied(self._endpoints(pose, pts.free_angle, pts.free_range))
        start = self._occupied(pose[:2])
        return float(hit.sum() + cfg.free_weight * free.sum() + cfg.start_weight * start)


@dataclass
class ClassicalPlan:
    pose: np.ndarray  # (3,) the localized start
    path: np.ndarray | None  # (HORIZON, 3) the expert's path from that start, None when it found none
    localize_s: float  # scan matching time (the matcher's per-map setup included)
    plan_s: float  # expert planning time


def plan_classical(occ: np.ndarray, world, scan: np.ndarray, goal: np.ndarray) -> ClassicalPlan:
    """Localize by scan matching, then plan with the A*/B-spline expert from the pose found.

    `world` is what the expert checks its spline against (the true geometry on synthetic
    scenes, the raster's cells on real maps).
    """
    from diffnav.sim.expert import plan_expert

    t0 = time.perf_counter()
    pose = ScanMatcher(occ).match(scan).pose
    t1 = time.perf_counter()
    path = plan_expert(occ, world, pose, goal)
    return ClassicalPlan(pose, path, t1 - t0, time.perf_counter() - t1)
