"""Global scan matching on a metric map at its own resolution, as Cartographer runs it.

Branch and bound over (x, y, heading) on the posted grid (Hess et al., "Real-Time Loop
Closure in 2D LIDAR SLAM", 2016): the score of a pose is the mean, over the scan's returns,
of a score grid at the cells the endpoints land in; precomputed max-pooled copies of that
grid bound the score of whole blocks of translations. It is the classical anchor of the
real-map evaluation (diffnav_eval.real_maps) and, seeded with diffusion proposals, the
exact global step that can follow them (same optimum, far fewer nodes when a proposal is
right). numpy + scipy only: importable by the server.
"""

import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from diffnav.metric_scan import metric_scan_points
from diffnav.se2 import wrap_angle


@dataclass(frozen=True)
class NativeMatcherConfig:
    """Cartographer's FastCorrelativeScanMatcher2D settings (global localization: the whole map)."""

    depth: int = 7  # branch_and_bound_depth: the coarsest precomputed grid pools 2**(depth - 1) cells
    sigma: float = 0.05  # meters: the score grid is exp(-d^2 / 2 sigma^2), d = distance to an obstacle cell
    dives: int = 32  # greedy depth-first dives from the best roots: the first incumbent
    chunk: int = 1 << 21  # gathered score lookups per numpy call


@dataclass
class NativeMatch:
    pose: np.ndarray  # (3,) metric: cell center and heading of the best leaf
    score: float  # mean score grid value at the scan's endpoints, in [0, 1]
    nodes_scored: int
    num_headings: int
    seconds: float


class NativeScanMatcher:
    """Branch and bound on a metric map at its own resolution, as Cartographer runs it (Hess et al.,
    2016): precomputed grids, grid h holding the max of the score grid over the 2^h x 2^h cells
    at and above-right of each cell, so the sum over a scan's endpoints on grid h bounds every
    translation of the block; headings every acos(1 - r^2 / (2 d_max^2)) over the full circle.

    Search order: greedy depth-first dives from the best roots give the incumbent (what
    Cartographer's depth-first search finds first), then every level is expanded at once in
    numpy, pruning nodes whose bound does not beat the incumbent: the same optimum as
    Cartographer's recursion, with Python's per-node cost amortized over arrays.
    """

    def __init__(self, occ_map, config: NativeMatcherConfig | None = None, free: np.ndarray | None = None):
        """`free` (H, W) bool: where the robot may be (default: every cell that is not an obstacle)."""
        self.config = config = config or NativeMatcherConfig()
        self.occ_map, self.res = occ_map, occ_map.resolution
        self.height, self.width = occ_map.grid.shape
        grid = occ_map.grid
        # Distance to the obstacles' surface, inside and out: thick obstacles score at their edges only.
        inside, outside = ndimage.distance_transform_edt(grid), ndimage.distance_transform_edt(~grid)
        surface = np.where(grid, inside, outside) * self.res - self.res / 2
        self._score = np.exp(-(surface**2) / (2 * config.sigma**2)).astype(np.float32)  # (H, W)
        allowed = ~grid if free is None else np.asarray(free, bool) & ~grid
        self._robot = allowed  # (H, W) bool: a block with no such cell is ruled out
        self.top = 2 ** (config.depth - 1)  # root block side, cells
        self.pad = None
        self._levels: list[np.ndarray] | None = None

    def _prepare(self, reach_cells: int) -> None:
        """The precomputed grids, padded by the scan's reach (built once, for the longest scan seen);
        the robot-position grid beside them, pooled the same way."""
        if self.pad is not None and self.pad >= reach_cells:
            return
        self.pad = reach_cells + self.top + 1
        self._levels, self._robot_levels = [], []
        for grid, out in ((self._score, self._levels), (self._robot, self._robot_levels)):  # max of bool: any
            cur = np.pad(grid, self.pad)  # zeros: no score, no robot
            self.stride = cur.shape[1]
            out.append(cur.ravel())
            for h in range(1, self.config.depth):
                b = 2 ** (h - 1)
                cur = cur.copy()
                np.maximum(cur[:-b], cur[b:], out=cur[:-b])  # row i only reads rows >= i: in place is safe
                np.maximum(cur[:, :-b], cur[:, b:], out=cur[:, :-b])
                out.append(cur.ravel())

    def match(
        self,
        ranges: np.ndarray,
        angles: np.ndarray,
        range_max: float = np.inf,
        window=None,
        exhaustive: bool = False,
        seeds: np.ndarray | None = None,
    ) -> NativeMatch:
        """The best pose for a metric scan (inf or >= range_max: no return).

        `exhaustive` scores every cell and heading instead (the same optimum, slowly: the
        reference the search is checked against). `seeds` (K, 3): poses whose leaves are scored first, so
        that a good guess (diffusion proposals) prunes the search from the start; the optimum
        found is the same.

        `window`: (center (3,), half_size_m, half_angle) to search only around a pose (a local
        or mode-restricted search); None searches the whole map and every heading.
        """
        t0 = time.perf_counter()
        ranges, angles = np.asarray(ranges, np.float64), np.asarray(angles, np.float64)
        hit = np.isfinite(ranges) & (ranges < range_max)
        if hit.sum() < 3:
            raise ValueError("scan has fewer than 3 returns: nothing to match against the map")
        r, a = ranges[hit], angles[hit]
        d_max = float(r.max())
        step = np.arccos(1.0 - self.res**2 / (2.0 * d_max**2))
        reach = int(np.ceil(d_max / self.res)) + 2
        self._prepare(reach)
        if window is None:
            count = int(np.ceil(np.pi / step))
            headings = wrap_angle(np.arange(-count, count) * (np.pi / count))
            c0, r0, c1, r1 = 0, 0, self.width, self.height
        else:
            center, half_m, half_angle = window
            count = max(1, int(np.ceil(half_angle / step)))
            headings = wrap_angle(center[2] + np.arange(-count, count + 1) * step)
            cc, rc = (np.asarray(center[:2]) - [self.occ_map.origin_x, self.occ_map.origin_y]) / self.res
            half = half_m / self.res
            c0, r0 = max(int(cc - half), 0), max(int(rc - half), 0)
            c1, r1 = (
                min(int(np.ceil(cc + half)) + 1, self.width),
                min(int(np.ceil(rc + half)) + 1, self.height),
            )
        theta = headings[:, None] + a[None]  # (Hd, K)
        # Endpoint offsets from the robot's cell center, rounded to cells, as flat offsets.
        ox = np.rint(r * np.cos(theta) / self.res).astype(np.int64)
        oy = np.rint(r * np.sin(theta) / self.res).astype(np.int64)
        offsets = (oy * self.stride + ox).astype(np.int32)  # (Hd, K); int32 halves the index traffic
        cols, rows = np.arange(c0, c1, self.top), np.arange(r0, r1, self.top)
        hd, ix, iy = np.meshgrid(np.arange(len(headings)), cols, rows, indexing="ij")
        nodes = np.stack([hd.ravel(), ix.ravel(), iy.ravel()], axis=1)  # (n, 3)
        level = self.config.depth - 1
        if exhaustive:
            hd, ix, iy = np.meshgrid(
                np.arange(len(headings)), np.arange(c0, c1), np.arange(r0, r1), indexing="ij"
            )
            nodes, level = np.stack([hd.ravel(), ix.ravel(), iy.ravel()], axis=1), 0
        bounds = self._bound(level, nodes, offsets)
        scored = len(nodes)
        best, best_node = self._dive(level, nodes, bounds, offsets, (c1, r1))
        if seeds is not None and len(seeds):  # leaves at given poses (e.g. proposals): a better incumbent
            seeds = np.asarray(seeds, np.float64).reshape(-1, 3)
            cell = np.floor((seeds[:, :2] - [self.occ_map.origin_x, self.occ_map.origin_y]) / self.res)
            turn = np.abs(np.angle(np.exp(1j * (headings[None, :] - seeds[:, 2:3]))))  # (K, Hd)
            leaves = np.stack([turn.argmin(axis=1), cell[:, 0], cell[:, 1]], axis=1).astype(np.int64)
            leaves = leaves[
                (leaves[:, 1] >= c0) & (leaves[:, 1] < c1) & (leaves[:, 2] >= r0) & (leaves[:, 2] < r1)
            ]
            if len(leaves):
                exact = self._bound(0, leaves, offsets)
                scored += len(leaves)
                if exact.max() > best:
                    best, best_node = float(exact.max()), leaves[int(np.argmax(exact))]
        scored += self.config.dives * 4 * level
        while level > 0 and len(nodes):
            keep = bounds > best
            nodes = self._children(nodes[keep], level, (c1, r1))
            level -= 1
            bounds = self._bound(level, nodes, offsets)
            scored += len(nodes)
            if level == 0 and len(nodes) and bounds.max() > best:
                best, best_node = float(bounds.max()), nodes[int(np.argmax(bounds))]
        pose = np.array(
            [
                self.occ_map.origin_x + (best_node[1] + 0.5) * self.res,
                self.occ_map.origin_y + (best_node[2] + 0.5) * self.res,
                headings[best_node[0]],
            ]
        )
        return NativeMatch(pose, best / len(r), scored, len(headings), time.perf_counter() - t0)

    def _bound(self, level: int, nodes: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Sum of grid `level` at each node's endpoints (exact at level 0).  # (n, 3) -> (n,)"""
        grid = self._levels[level]
        base = ((nodes[:, 2] + self.pad) * self.stride + nodes[:, 1] + self.pad).astype(np.int32)  # (n,)
        out = np.where(self._robot_levels[level].take(base), 0.0, -1e6)  # no free cell in the block: out
        chunk = max(1, self.config.chunk // offsets.shape[1])
        for s in range(0, len(nodes), chunk):
            out[s : s + chunk] += grid.take(base[s : s + chunk, None] + offsets[nodes[s : s + chunk, 0]]).sum(
                axis=1
            )
        return out

    def _children(self, nodes: np.ndarray, level: int, limit) -> np.ndarray:
        """The four sub-blocks of each block of side 2^level, inside the window.  # (n, 3) -> (m, 3)"""
        b = 2 ** (level - 1)
        shifts = np.array([[0, 0, 0], [0, b, 0], [0, 0, b], [0, b, b]])
        children = (nodes[:, None, :] + shifts[None]).reshape(-1, 3)
        return children[(children[:, 1] < limit[0]) & (children[:, 2] < limit[1])]

    def _dive(self, level, nodes, bounds, offsets, limit) -> tuple[float, np.ndarray]:
        """Greedy dives from the best roots to leaves: the best child at every level.  # -> score, node"""
        take = np.argsort(-bounds)[: self.config.dives]
        current = nodes[take]  # (D, 3)
        for lv in range(level, 0, -1):
            kids = self._children(current, lv, (np.inf, np.inf)).reshape(len(current), 4, 3)
            inside = (kids[..., 1] < limit[0]) & (kids[..., 2] < limit[1])  # (D, 4)
            scores = np.where(
                inside, self._bound(lv - 1, kids.reshape(-1, 3), offsets).reshape(-1, 4), -np.inf
            )
            current = kids[np.arange(len(current)), scores.argmax(axis=1)]
        leaf = self._bound(0, current, offsets)
        k = int(np.argmax(leaf))
        return float(leaf[k]), current[k]


def seeded_match(matcher: NativeScanMatcher, model, proposals, ranges, angles, range_max, k: int = 24):
    """Global localization at native resolution from diffusion proposals: the k proposals of lowest
    scan cost refined (`model`: a diffnav.metric_scan.MetricScanModel of the same map), the exact
    global branch and bound seeded with them, its answer refined.  # (S, 3) metric -> (3,), float

    The answer is the classical matcher's optimum whatever the proposals; right proposals make
    the search prune almost everything.
    """
    points = metric_scan_points(ranges, angles, range_max)
    proposals = np.asarray(proposals, np.float64).reshape(-1, 3)
    costs = model.cost(proposals, points)
    refined, _ = model.refine(proposals[np.argsort(costs)[:k]], points)
    found = matcher.match(ranges, angles, range_max, seeds=refined)
    pose, cost = model.refine(found.pose[None], points)
    return pose[0], float(cost[0])
