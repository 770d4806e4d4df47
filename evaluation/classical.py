"""The classical baseline: global localization by correlative scan matching, then the expert planner.

This is the pipeline a robotics user would otherwise run. The scan is scored by the
measurement model of diffnav.scan_model (a likelihood field from the map's Euclidean
distance transform, with a free-space penalty for rays that would cross an obstacle),
the same cost that scores the diffusion model's samples in "scan" selection. It is
searched over (x, y, heading) by branch and bound on a translation grid, like Cartographer's
correlative matcher (Hess et al., 2016): min-pooled copies of the cost fields give lower
bounds for whole blocks of translations, so most of the grid is never scored. The best
candidates are refined by `scipy.optimize.least_squares` on the continuous field.
"""

import time
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from diffnav.constants import CELL
from diffnav.scan_model import ScanModel, ScanModelConfig, ScanPoints, endpoints
from diffnav.se2 import wrap_angle


@dataclass(frozen=True)
class MatcherConfig:
    search_upsample: int = 2  # translation grid cells per map pixel (grid step = CELL / search_upsample)
    num_headings: int = 128  # heading grid over the full circle
    levels: int = 5  # branch-and-bound levels: the coarsest block spans 2**levels grid cells per axis
    keep_margin: float = 2.0  # leaves within this cost of the best are kept as candidates
    num_refine: int = 6  # distinct candidates refined by least squares
    scan: ScanModelConfig = ScanModelConfig()  # the cost being searched (diffnav.scan_model)


@dataclass
class MatchResult:
    pose: np.ndarray  # (3,) best refined pose
    cost: float  # its cost, in units of one missed ray
    candidates: np.ndarray  # (C, 3) refined candidates, best first
    candidate_costs: np.ndarray  # (C,)
    nodes_scored: int  # search nodes scored at all levels (exhaustive search scores every leaf)
    seconds: float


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
        self.model = ScanModel(occ, config.scan)
        self.occ, self.size, self.field = occ, occ.shape[0], self.model.field
        self.grid = self.size * config.search_upsample  # translation grid cells per axis
        self.grid_step = 2.0 / self.grid
        # Fields on an index grid padded so that every endpoint of every node can be looked up.
        self.pad = int(np.ceil(2.0 * np.sqrt(2.0) / self.grid_step)) + 2**config.levels + 2
        n = self.grid + 2 * self.pad
        centers = -1.0 + (np.arange(n) - self.pad + 0.5) * self.grid_step  # (n,)
        ys, xs = np.meshgrid(centers, centers, indexing="ij")
        points = np.stack([xs, ys], axis=-1)  # (n, n, 2)
        clip = config.scan.hit_clip * CELL
        hit_cost = (np.minimum(np.abs(self.field(points)) / clip, 1.0) ** 2).astype(np.float32)  # (n, n)
        occupied = self.model.occupied(points).astype(np.float32)  # (n, n)
        self.hit_levels = [f.ravel() for f in _pool_min(hit_cost, config.levels)]
        self.occ_levels = [f.ravel() for f in _pool_min(occupied, config.levels)]
        self.headings = wrap_angle(2.0 * np.pi * np.arange(config.num_headings) / config.num_headings)

    def match(
        self, scan: np.ndarray, angles: np.ndarray | None = None, exhaustive: bool = False
    ) -> MatchResult:
        """Best pose for `scan` (normalized ranges, inf = no hit), rays at `angles` from the heading.

        `exhaustive` scores every grid pose instead of branch and bound (same optimum, slower:
        kept as the reference the search is checked and timed against).
        """
        t0 = time.perf_counter()
        pts = ScanPoints.from_scan(scan, angles, self.config.scan)
        if pts.hit_range.size == 0:
            raise ValueError("scan has no hits: nothing to match against the map")
        search = self._exhaustive if exhaustive else self._branch_and_bound
        leaves, leaf_costs, scored = search(self._offsets(pts))
        seeds = self._distinct(leaves, leaf_costs)
        refined = np.array([self._refine(s, pts) for s in seeds])  # (C, 3)
        costs = self.model.cost(refined, pts)  # (C,)
        order = np.argsort(costs)
        return MatchResult(
            refined[order[0]],
            float(costs[order[0]]),
            refined[order],
            costs[order],
            scored,
            time.perf_counter() - t0,
        )

    def _offsets(self, pts: ScanPoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
        weights = np.full(free_range.shape, cfg.scan.free_weight, dtype=np.float32)
        weights[-1] = cfg.scan.start_weight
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

    def _refine(self, seed: np.ndarray, pts: ScanPoints) -> np.ndarray:
        """Least-squares fit of the endpoints to the signed distance field, robust to outlier rays."""
        clip = self.config.scan.hit_clip * CELL

        def residuals(p):
            return self.field(endpoints(p[None], pts.hit_rays)[0]) / clip

        fit = optimize.least_squares(
            residuals, seed, loss="soft_l1", f_scale=0.5, diff_step=1e-3, max_nfev=50, x_scale=[1, 1, 1]
        )
        return np.array([fit.x[0], fit.x[1], wrap_angle(fit.x[2])])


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
