"""Budgeted multi-resolution scan search on a metric map: the global step of the posted-map stage.

The exact branch and bound (diffnav.scan_match) finds the optimum but its time is unbounded in
numpy (18-23 s on some 30 m maps: at 0.02 m the root alone is thousands of headings). This is
the approximate, bounded variant of the same multi-resolution idea (Olson, "Real-time
correlative scan matching", 2009; Cartographer's precomputed grids):

- per map, once: a pyramid of score grids (diffnav.score_pyramid), level l with cells of
  `cell_l` meters. Each holds exp(-d^2 / 2 sigma_l^2), d the smallest distance to the
  obstacles' surface anywhere in the cell and its 8 neighbours (so a pose a cell off, or an
  endpoint anywhere in the cell, is never scored worse than at the truth), sigma_l
  proportional to the cell;
- per scan: every robot cell of the root level x headings every cell / typical range is scored
  (the root is chosen coarse enough that this stays within `root_nodes`), the best `beam`
  nodes are kept, and each level down their children (the 4 x 4 cells around, 3 headings at
  half the step) are scored and the best `beam` kept again; seed poses (diffusion proposals)
  join the beam at the level nearest `seed_cell` with a window around each.

The work is fixed by the budgets (root nodes, beam width, levels, seeds), not by the map or
the scan, so the worst case is bounded; the answer is approximate (the beam may drop the
truth), which the caller's native-resolution refinement and cost then judge.
"""

from dataclasses import dataclass

import numpy as np

from diffnav.score_pyramid import ScoreLevel, pool_blocks
from diffnav.se2 import wrap_angle


@dataclass(frozen=True)
class SearchConfig:
    finest: float = 0.05  # meters: the finest level's cell (never finer than the map's own)
    sigma: float = 0.75  # score width per cell of its level
    root_nodes: int = 200_000  # root positions x headings at most: picks the root level
    max_root_cell: float = 0.7  # meters: a root coarser than this loses the truth (1.28 m did on 82 m maps)
    max_root_nodes: int = 1_000_000  # the root may grow to this to stay at max_root_cell (large maps)
    retry_root_nodes: int = 4_000_000  # a second pass's root at most (on retry_rays returns)
    retry_rays: int = 16
    root_heading_step: float = 0.12  # radians at most between root headings
    beam: int = 384  # nodes kept per level
    rays: int = 64  # rays used by the search (the scan's returns thinned evenly)
    seed_cell: float = 0.2  # meters: seeds join the beam at the level nearest this cell
    seed_window: float = 0.5  # meters each side of a seed, at that level
    seed_angle: float = 0.35  # radians each side of a seed
    seed_nodes: int = 20_000  # seed window nodes at most (the first seeds' windows are kept)
    keep: int = 24  # distinct poses returned, best first
    distinct_xy: float = 0.3  # meters: poses closer than this (and distinct_angle) count as one
    distinct_angle: float = 0.2
    dilate: int = 1  # min-filter size of the distance per level (1: none; 3 blurred the root: 46% vs 92%)
    root_rays: int = 64  # rays scored at the root level
    ring: int = 0  # child cells around a node's own 2 x 2 (1: 4 x 4 x 3 = 48 children, 0: 12)
    near_slack: float = 0.1  # meters of range noise in "no farther from an obstacle than the shortest return"
    near_skip: float = (
        0.25  # share of the shortest returns that may hit things the map lacks (a person: 8 of 64)
    )
    free_cell: float = 0.1  # meters: levels this fine also charge free-space checks in obstacles
    free_weight: float = 1.0  # score lost when every free-space check lands in an obstacle block
    free_points: int = 96  # free-space checks used (thinned evenly)
    max_reach: float = 20.0  # meters: the grids are padded this far; longer returns are not searched


@dataclass
class Found:
    """A search's answer."""

    poses: np.ndarray  # (C, 3) metric, best first, distinct
    scores: (
        np.ndarray
    )  # (C,) mean score grid value at the endpoints (finest level), less the free-space charge
    nodes: int  # nodes scored: the work, bounded by ScanSearch.budget


class ScanSearch:
    """The per-map pyramid (build once per map, cache with the map) and the bounded search."""

    def __init__(
        self,
        surface: np.ndarray,
        resolution: float,
        origin,
        config: SearchConfig | None = None,
        robot: np.ndarray | None = None,
    ):
        """`surface` (H, W) meters to the obstacles' surface (0 on obstacle cells); `robot` (H, W)
        bool where the robot may be (default: every cell off the obstacles)."""
        self.config = config = config or SearchConfig()
        self.res = float(resolution)
        self.origin = np.asarray(origin, np.float64)  # (2,) map-frame x, y of cell (0, 0)'s corner
        surface = np.asarray(surface, np.float32)
        robot = surface > 0 if robot is None else np.asarray(robot, bool)
        self.shape = surface.shape
        factor = max(1, int(round(config.finest / self.res)))
        self.levels: list[ScoreLevel] = []
        d, free = pool_blocks(surface, factor, np.minimum), pool_blocks(robot, factor, np.maximum)
        cell = self.res * factor
        while True:
            self.levels.append(ScoreLevel(d, free, cell, config.sigma, config.max_reach, config.dilate))
            if max(d.shape) <= 2:  # thin maps too: the root must fit root_nodes
                break
            d, free, cell = pool_blocks(d, 2, np.minimum), pool_blocks(free, 2, np.maximum), cell * 2

    @property
    def nbytes(self) -> int:
        return sum(level.nbytes for level in self.levels)

    @classmethod
    def from_metric_model(cls, model, config: SearchConfig | None = None) -> "ScanSearch":
        """From a diffnav.metric_scan.MetricScanModel: its signed distance field, no second transform."""
        field = model.field.field
        m = field.margin
        values = field.values[m : field.values.shape[0] - m, m : field.values.shape[1] - m]
        surface = np.maximum(values, 0.0) * model.field.scale  # (H, W) meters, 0 inside obstacles
        occ = model.occ_map
        return cls(surface, occ.resolution, (occ.origin_x, occ.origin_y), config, robot=~occ.grid)

    def _root(self, reach: float, limit: float, finer: int = 0) -> tuple[int, int]:
        """The root level and its heading count: the finest level whose robot cells within `limit`
        of an obstacle x headings fit root_nodes (counted from the coarsest up, so the big levels
        are rarely counted); on large maps, where that level's cells are coarser than
        max_root_cell (a blur that loses the truth), the finest level of cells <= max_root_cell
        as long as it fits max_root_nodes; `finer` levels below that while they fit
        retry_root_nodes (a second pass when the first found no good fit)."""
        cfg = self.config
        best, fine = len(self.levels) - 1, None
        for i in range(len(self.levels) - 1, -1, -1):
            level = self.levels[i]
            nodes = level.robots(limit).sum() * _heading_count(level.cell, reach, cfg.root_heading_step)
            if nodes <= cfg.root_nodes:
                best = i
            if level.cell <= cfg.max_root_cell * (1 + 1e-9) and nodes <= cfg.max_root_nodes and fine is None:
                fine = i  # the coarsest level fine enough: the cheapest root that keeps the truth
            if nodes > max(cfg.root_nodes, cfg.max_root_nodes):
                break
        if self.levels[best].cell > cfg.max_root_cell and fine is not None:
            best = fine
        for _ in range(finer):
            level = self.levels[max(best - 1, 0)]
            nodes = level.robots(limit).sum() * _heading_count(level.cell, reach, cfg.root_heading_step)
            if best == 0 or nodes > cfg.retry_root_nodes:
                break
            best -= 1
        return best, _heading_count(self.levels[best].cell, reach, cfg.root_heading_step)

    def search(
        self,
        hit_range: np.ndarray,
        hit_angle: np.ndarray,
        seeds: np.ndarray | None = None,
        whole: bool = True,
        free_range: np.ndarray | None = None,
        free_angle: np.ndarray | None = None,
        finer: int = 0,
    ) -> Found:
        """Candidate poses for a scan's returns (ranges in meters, angles relative to the heading),
        best first, with their search scores.  # (K,), (K,) -> Found (empty below 3 returns)

        `seeds` (M, 3) metric poses (diffusion proposals) join the beam with a window around
        each at the level nearest seed_cell; `whole` False searches those windows only (no root).
        `free_range`, `free_angle` (F,): points that must be free (diffnav.scan_model.ScanPoints'
        free checks): on levels of cells <= free_cell their share in obstacle blocks costs
        free_weight, so a pose whose endpoints fit but whose rays cross walls (the mirror image of
        the room behind a wall) loses to the truth. `finer`: the root that many levels finer
        (within retry_root_nodes, on retry_rays returns): the second pass of `locate`.
        Nodes are integer (column, row, heading index) at each level's cell and heading step.
        """
        cfg = self.config
        r, a = np.asarray(hit_range, np.float64), np.asarray(hit_angle, np.float64)
        keep = np.isfinite(r) & (r < cfg.max_reach)
        r, a = r[keep], a[keep]
        if len(r) < 3:  # nothing to match against the map
            return Found(np.zeros((0, 3)), np.zeros(0, np.float32), 0)
        if len(r) > cfg.rays:
            pick = np.linspace(0, len(r) - 1, cfg.rays).round().astype(np.int64)
            r, a = r[pick], a[pick]
        free = None
        if free_range is not None and np.any(np.asarray(free_range) < cfg.max_reach):
            fr, fa = np.asarray(free_range, np.float64), np.asarray(free_angle, np.float64)
            near = np.isfinite(fr) & (fr < cfg.max_reach)  # the grids' padding reaches no farther
            fr, fa = fr[near], fa[near]
            pick = np.linspace(0, len(fr) - 1, min(cfg.free_points, len(fr))).round().astype(np.int64)
            free = (fr[pick], fa[pick], cfg.free_weight)
        seeds = None if seeds is None else np.asarray(seeds, np.float64).reshape(-1, 3)
        if not whole and (seeds is None or not len(seeds)):
            raise ValueError("a windowed search needs seeds")
        # The robot is no farther from a mapped obstacle than its shortest return on one: open
        # space beyond that (a hall's middle, an unknown border posted as free) holds no
        # candidate. The near_skip shortest returns may be things the map lacks (people, carts).
        skip = min(int(cfg.near_skip * len(r)), len(r) - 1)
        limit = float(np.partition(r, skip)[skip]) + cfg.near_slack + self.res
        root, count_root = self._root(float(np.median(r)), limit, finer)
        count = count_root
        seed_level = int(np.argmin([abs(lv.cell - cfg.seed_cell) for lv in self.levels[: root + 1]]))
        if whole and root > 0:
            seed_level = min(seed_level, root - 1)
        nodes, scored = np.zeros((0, 3), np.int64), 0
        if whole:
            level = self.levels[root]
            rays = cfg.retry_rays if finer else cfg.root_rays
            thin = np.linspace(0, len(r) - 1, min(rays, len(r))).round().astype(np.int64)
            grid, cells = level.score_all(count, r[thin], a[thin], level.robots(limit))  # (T, P), (P, 2)
            scored += grid.size
            flat = grid.ravel()
            top = (
                np.argpartition(-flat, cfg.beam)[: cfg.beam] if flat.size > cfg.beam else np.arange(flat.size)
            )
            heading, cell = np.divmod(top, len(cells))
            nodes = np.column_stack([cells[cell], heading]).astype(np.int64)  # (beam, 3)
            if root == 0 and seeds is not None and len(seeds):  # the finest level is the root: seeds join it
                more = self._seed_nodes(level, seeds, count)
                more[:, 2] %= count
                nodes = np.concatenate([nodes, more[level.inside(more, limit)]])
            scored += len(nodes)
            charge = free if level.cell <= cfg.free_cell + 1e-9 else None
            nodes, scores = _best(nodes, level.score(nodes, r, a, count, charge), cfg.beam)
        top = root - 1 if whole else seed_level  # the first level whose nodes come from the one above
        for i in range(top, -1, -1):
            level, count = self.levels[i], count_root << (root - i)
            kids = ((nodes * 2)[:, None, :] + _shifts(cfg.ring)[None]).reshape(-1, 3)  # (c n, 3)
            if i == seed_level and seeds is not None and len(seeds):
                kids = np.concatenate([kids, self._seed_nodes(level, seeds, count)])
            kids[:, 2] %= count
            kids = kids[level.inside(kids, limit)]
            if not len(kids):  # every seed off the robot cells
                return Found(np.zeros((0, 3)), np.zeros(0, np.float32), scored)
            key = (kids[:, 2] * level.h + kids[:, 1]) * level.w + kids[:, 0]
            kids = kids[np.unique(key, return_index=True)[1]]
            scored += len(kids)
            charge = free if level.cell <= cfg.free_cell + 1e-9 else None
            nodes, scores = _best(kids, level.score(kids, r, a, count, charge), cfg.beam)
        level = self.levels[0]
        poses = np.column_stack(
            [
                self.origin + (nodes[:, :2] + 0.5) * level.cell,
                wrap_angle(nodes[:, 2] * (2 * np.pi / count) - np.pi),
            ]
        )  # (n, 3) metric, best first
        keep = _distinct(poses, cfg.distinct_xy, cfg.distinct_angle, cfg.keep)
        return Found(poses[keep], scores[keep], scored)

    def budget(self) -> int:
        """The most nodes one search scores, whatever the scan and seeds: the root (the coarsest
        level always fits: <= 4 cells; a finer pass, retry_root_nodes) and its beam scored again
        on every return, then per level
        the beam's children, and seed_nodes.  # -> nodes"""
        cfg = self.config
        last = self.levels[-1]
        coarsest = last.robot_cells * _heading_count(last.cell, cfg.max_reach, cfg.root_heading_step)
        root = max(cfg.root_nodes, cfg.max_root_nodes, cfg.retry_root_nodes, coarsest)
        return root + cfg.beam + (len(self.levels) - 1) * cfg.beam * len(_shifts(cfg.ring)) + cfg.seed_nodes

    def _seed_nodes(self, level, seeds: np.ndarray, count: int) -> np.ndarray:
        """A window of nodes around each seed at `level` (`count` headings).  # (K, 3) metric -> (n, 3)"""
        cfg = self.config
        half = int(np.ceil(cfg.seed_window / level.cell))
        turn = int(np.ceil(cfg.seed_angle / (2 * np.pi / count)))
        cells = np.floor((seeds[:, :2] - self.origin) / level.cell)  # (K, 2)
        heading = np.round((wrap_angle(seeds[:, 2]) + np.pi) / (2 * np.pi / count))  # (K,)
        span = np.arange(-half, half + 1)
        dc, dr, dt = np.meshgrid(span, span, np.arange(-turn, turn + 1), indexing="ij")
        offsets = np.stack([dc.ravel(), dr.ravel(), dt.ravel()], axis=1)  # (w, 3)
        base = np.column_stack([cells, heading]).astype(np.int64)  # (K, 3)
        ok = np.isfinite(seeds).all(axis=1)
        return (base[ok][:, None, :] + offsets[None]).reshape(-1, 3)[
            : cfg.seed_nodes
        ]  # the first seeds' first


def _heading_count(cell: float, reach: float, max_step: float) -> int:
    return int(np.ceil(2 * np.pi / min(max_step, cell / max(reach, cell))))


def _best(nodes: np.ndarray, scores: np.ndarray, k: int):
    if len(nodes) > k:
        top = np.argpartition(-scores, k)[:k]
        nodes, scores = nodes[top], scores[top]
    order = np.argsort(-scores, kind="stable")
    return nodes[order], scores[order]


def _shifts(ring: int) -> np.ndarray:
    """Children of a node one level down: its 2 x 2 cells with `ring` cells around, 3 headings.  # (c, 3)"""
    span = np.arange(-ring, 2 + ring)
    return np.stack(np.meshgrid(span, span, np.arange(-1, 2), indexing="ij"), axis=-1).reshape(-1, 3)


def _distinct(poses: np.ndarray, xy: float, angle: float, k: int) -> np.ndarray:
    """Indices of the first k poses none of which is within (xy, angle) of an earlier kept one
    (greedy non-maximum suppression in the given order).  # (n, 3) -> (<= k,)"""
    alive = np.ones(len(poses), bool)
    kept: list[int] = []
    while len(kept) < k and alive.any():
        i = int(np.argmax(alive))
        kept.append(i)
        d = np.hypot(poses[:, 0] - poses[i, 0], poses[:, 1] - poses[i, 1])
        turn = np.abs(np.angle(np.exp(1j * (poses[:, 2] - poses[i, 2]))))
        alive &= ~((d < xy) & (turn < angle))
    return np.array(kept, np.int64)


def locate(
    model,
    search: ScanSearch,
    points,
    seeds: np.ndarray | None = None,
    accept: float | None = None,
    retry: float | None = None,
):
    """Pose hypotheses for a scan at the map's own resolution, lowest cost first, every candidate
    refined on `model` (a diffnav.metric_scan.MetricScanModel of the map) and judged by its full
    cost.  # seeds (M, 3) metric -> (C, 3), (C,), passes (0: seed windows only, 1, or 2)

    The whole map is searched with the seeds' windows in the beam, and the seeds themselves are
    candidates. With `retry` (cost per return), a best fit worse than that searches again from a
    finer root (a cluttered large map whose coarse root saturates). With `accept`, the seeds'
    windows are searched alone first and a fit that good ends it: faster, but on a symmetric
    map the twin pose is then never seen and the confidence overstated, so the engine does not
    (docs/REAL_MAPS.md). `points`: the scan as diffnav.scan_model.ScanPoints in meters.
    """
    r, a, fr, fa = points.hit_range, points.hit_angle, points.free_range, points.free_angle
    pools, costs = [], []
    if seeds is not None and len(seeds):
        seeds = np.asarray(seeds, np.float64).reshape(-1, 3)
        if accept is not None:
            found = search.search(r, a, seeds, False, fr, fa).poses
            refined, cost = model.refine(np.concatenate([seeds, found]), points)
            if cost.min() <= accept * len(r):
                return (*_ranked(refined, cost, search.config), 0)
        else:
            refined, cost = seeds, model.cost(seeds, points)
        pools.append(refined), costs.append(cost)
    passes = 0
    for finer in (0, 1):
        found = search.search(r, a, seeds, True, fr, fa, finer).poses
        refined, cost = model.refine(found, points)
        pools.append(refined), costs.append(cost)
        passes += 1
        best = min(float(c.min()) if len(c) else np.inf for c in costs)
        if retry is None or best <= retry * len(r):
            break
    return (*_ranked(np.concatenate(pools), np.concatenate(costs), search.config), passes)


def _ranked(poses: np.ndarray, costs: np.ndarray, cfg: SearchConfig):
    """Finite poses by cost, one per (distinct_xy, distinct_angle) neighbourhood.

    # (n, 3), (n,) -> (C, 3), (C,)
    """
    ok = np.isfinite(costs)
    poses, costs = poses[ok], costs[ok]
    order = np.argsort(costs, kind="stable")
    keep = order[_distinct(poses[order], cfg.distinct_xy, cfg.distinct_angle, len(order))]
    return poses[keep], costs[keep]
