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
    # Heading blocks of 2**heading_levels headings at the root, bounded by dilating each endpoint's
    # window by how far the block's headings move it (0: one heading per root, as Cartographer).
    heading_levels: int = 0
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
            for h in range(1, self.config.depth + 1):  # one level more than the roots: heading blocks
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
            theta0, dstep = -np.pi, np.pi / count  # heading hd = theta0 + hd * dstep (before wrapping)
            headings = wrap_angle(theta0 + np.arange(2 * count) * dstep)
            c0, r0, c1, r1 = 0, 0, self.width, self.height
        else:
            center, half_m, half_angle = window
            count = max(1, int(np.ceil(half_angle / step)))
            theta0, dstep = center[2] - count * step, step
            headings = wrap_angle(theta0 + np.arange(2 * count + 1) * dstep)
            cc, rc = (np.asarray(center[:2]) - [self.occ_map.origin_x, self.occ_map.origin_y]) / self.res
            half = half_m / self.res
            c0, r0 = max(int(cc - half), 0), max(int(rc - half), 0)
            c1, r1 = (
                min(int(np.ceil(cc + half)) + 1, self.width),
                min(int(np.ceil(rc + half)) + 1, self.height),
            )
        scan = _ScanOffsets(self, r, a, theta0, dstep, len(headings))
        top_k = self.config.heading_levels if not exhaustive else 0
        stages = [(k, self.config.depth - 1) for k in range(top_k, -1, -1)]
        stages += [(0, h) for h in range(self.config.depth - 2, -1, -1)]  # (heading level, translation level)
        if exhaustive:
            stages = [(0, 0)]
        k, h = stages[0]
        hd, ix, iy = np.meshgrid(
            np.arange(0, len(headings), 2**k), np.arange(c0, c1, 2**h), np.arange(r0, r1, 2**h), indexing="ij"
        )
        nodes = np.stack([hd.ravel(), ix.ravel(), iy.ravel()], axis=1)  # (n, 3) heading, column, row
        limit = (len(headings), c1, r1)
        bounds = scan.bound(stages[0], nodes)
        scored = len(nodes)
        best, best_node = self._dive(stages, nodes, bounds, scan, limit)
        scored += self.config.dives * 4 * (len(stages) - 1)
        if seeds is not None and len(seeds):  # leaves at given poses (e.g. proposals): a better incumbent
            seeds = np.asarray(seeds, np.float64).reshape(-1, 3)
            cell = np.floor((seeds[:, :2] - [self.occ_map.origin_x, self.occ_map.origin_y]) / self.res)
            turn = np.abs(np.angle(np.exp(1j * (headings[None, :] - seeds[:, 2:3]))))  # (K, Hd)
            leaves = np.stack([turn.argmin(axis=1), cell[:, 0], cell[:, 1]], axis=1).astype(np.int64)
            leaves = leaves[
                (leaves[:, 1] >= c0) & (leaves[:, 1] < c1) & (leaves[:, 2] >= r0) & (leaves[:, 2] < r1)
            ]
            if len(leaves):
                exact = scan.bound((0, 0), leaves)
                scored += len(leaves)
                if exact.max() > best:
                    best, best_node = float(exact.max()), leaves[int(np.argmax(exact))]
        for stage, child in zip(stages[:-1], stages[1:], strict=True):
            if not len(nodes):
                break
            kids, valid = _children(nodes[bounds > best], stage, limit)
            nodes = kids[valid]
            bounds = scan.bound(child, nodes)
            scored += len(nodes)
        if stages[-1] == (0, 0) and len(nodes) and bounds.max() > best:
            best, best_node = float(bounds.max()), nodes[int(np.argmax(bounds))]
        pose = np.array(
            [
                self.occ_map.origin_x + (best_node[1] + 0.5) * self.res,
                self.occ_map.origin_y + (best_node[2] + 0.5) * self.res,
                headings[best_node[0]],
            ]
        )
        return NativeMatch(pose, best / len(r), scored, len(headings), time.perf_counter() - t0)

    def _dive(self, stages, nodes, bounds, scan, limit) -> tuple[float, np.ndarray]:
        """Greedy dives from the best roots to leaves: the best child at every stage.  # -> score, node"""
        current = nodes[np.argsort(-bounds)[: self.config.dives]]  # (D, 3)
        for stage, child in zip(stages[:-1], stages[1:], strict=True):
            kids, valid = _children(current, stage, limit)  # (D, c, 3), (D, c)
            scores = np.full(valid.shape, -np.inf)
            scores[valid] = scan.bound(child, kids[valid])
            current = kids[np.arange(len(current)), scores.argmax(axis=1)]
        leaf = scan.bound((0, 0), current)
        best = int(np.argmax(leaf))
        return float(leaf[best]), current[best]


def _children(nodes: np.ndarray, stage: tuple[int, int], limit) -> tuple[np.ndarray, np.ndarray]:
    """Split each node of `stage`: its heading block in two (while k > 0), else its translation block
    in four; children starting past `limit` (headings, columns, rows) are invalid.

    # (n, 3) -> (n, c, 3), (n, c)
    """
    k, h = stage
    if k > 0:
        shifts = np.array([[0, 0, 0], [2 ** (k - 1), 0, 0]])
    else:
        b = 2 ** (h - 1)
        shifts = np.array([[0, 0, 0], [0, b, 0], [0, 0, b], [0, b, b]])
    kids = nodes[:, None, :] + shifts[None]  # (n, c, 3)
    valid = (kids[..., 0] < limit[0]) & (kids[..., 1] < limit[1]) & (kids[..., 2] < limit[2])
    return kids, valid


class _ScanOffsets:
    """One scan's endpoint offsets for every heading block, and the bound of a node of any stage.

    A node (hd, ix, iy) of stage (k, h) stands for headings hd .. hd + 2^k - 1 and translations
    [ix, ix + 2^h) x [iy, iy + 2^h). Each endpoint is looked up at the block's middle heading;
    the block's headings move it by at most the chord r * (2^k - 1) / 2 * dstep, plus a cell of
    rounding, so its window is the translation block dilated by that many cells d: the max over
    it is read from the pooled grid whose window 2^L >= 2^h + 2d, shifted by -d (a point whose
    window no grid covers counts 1, the score grid's largest value). At k = 0 the bound is
    Cartographer's, and at (0, 0) the exact score.
    """

    def __init__(self, matcher: NativeScanMatcher, r, a, theta0: float, dstep: float, count: int):
        self.m = matcher
        self.r, self.a, self.theta0, self.dstep, self.count = r, a, theta0, dstep, count
        self._offsets: dict[int, np.ndarray] = {}
        self._groups: dict[tuple[int, int], list] = {}

    def offsets(self, k: int) -> np.ndarray:
        """Flat endpoint offsets at each block's middle heading.  # (ceil(Hd / 2^k), K) int32"""
        if k not in self._offsets:
            starts = np.arange(0, self.count, 2**k)
            theta = self.theta0 + (starts + (2**k - 1) / 2.0) * self.dstep  # (B,)
            phi = theta[:, None] + self.a[None]  # (B, K)
            ox = np.rint(self.r * np.cos(phi) / self.m.res).astype(np.int64)
            oy = np.rint(self.r * np.sin(phi) / self.m.res).astype(np.int64)
            self._offsets[k] = (oy * self.m.stride + ox).astype(np.int32)
        return self._offsets[k]

    def groups(self, stage: tuple[int, int]) -> tuple[list, np.ndarray]:
        """The endpoints of a stage grouped by the pooled grid they read (None: none covers their
        window), and each endpoint's flat shift to its window's corner.  # -> [(level, (G,))], (K,)"""
        if stage not in self._groups:
            k, h = stage
            dilation = np.zeros(len(self.r), np.int64)
            if k > 0:
                dilation = np.ceil(self.r * (2**k - 1) / 2.0 * self.dstep / self.m.res + 1.0).astype(np.int64)
            level = np.where(dilation == 0, h, np.ceil(np.log2(2**h + 2 * dilation)).astype(np.int64))
            groups = [
                (int(lv) if lv <= self.m.config.depth else None, np.flatnonzero(level == lv))
                for lv in np.unique(level)
            ]
            self._groups[stage] = (groups, (dilation * (self.m.stride + 1)).astype(np.int32))
        return self._groups[stage]

    def bound(self, stage: tuple[int, int], nodes: np.ndarray) -> np.ndarray:
        """Upper bound of the score over each node's block (exact at (0, 0)).  # (n, 3) -> (n,)"""
        k, h = stage
        m = self.m
        base = ((nodes[:, 2] + m.pad) * m.stride + nodes[:, 1] + m.pad).astype(np.int32)  # (n,)
        out = np.where(m._robot_levels[h].take(base), 0.0, -1e6)  # no free cell in the block: out
        groups, shift = self.groups(stage)
        offsets = self.offsets(k) - shift  # (B, K): each endpoint at its window's corner
        block = nodes[:, 0] >> k  # (n,)
        for lv, sel in groups:
            if lv is None:
                out += len(sel)  # each such endpoint's score is at most 1
                continue
            grid, part = m._levels[lv], offsets[:, sel]
            chunk = max(1, m.config.chunk // len(sel))
            for s in range(0, len(nodes), chunk):
                out[s : s + chunk] += grid.take(base[s : s + chunk, None] + part[block[s : s + chunk]]).sum(
                    axis=1
                )
        return out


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
