"""The score pyramid of the bounded scan search (diffnav.scan_search): one level's grids and the
block reduction that builds the next, coarser one.

Its own module because it is the search's data, built once per map and cached with it, apart
from the search that walks it: each level's padded score grid, robot cells and obstacle blocks,
and the gathers that score nodes on them.
"""

import numpy as np
from scipy import ndimage


class ScoreLevel:
    """One level of the pyramid: its score grid, padded by the longest range so that endpoint
    gathers need no bounds checks."""

    def __init__(self, d: np.ndarray, free: np.ndarray, cell: float, sigma: float, reach: float, dilate: int):
        self.cell, self.free = cell, free  # free (h, w) bool: a robot cell
        self.robot_cells = int(free.sum())
        self.near = d.astype(
            np.float32
        )  # (h, w) meters: the closest any point of the block is to an obstacle
        blocked = d <= 0
        d = ndimage.minimum_filter(d, size=dilate, mode="nearest") if dilate > 1 else d  # a cell off
        score = np.exp(-(d.astype(np.float64) ** 2) / (2 * (sigma * cell) ** 2)).astype(np.float32)
        self.pad = int(np.ceil(reach / cell)) + 2
        self.h, self.w = d.shape
        self.grid = np.pad(score, self.pad)  # (h + 2p, w + 2p): zeros past the edges
        self.stride = self.grid.shape[1]
        self.flat = self.grid.ravel()
        self.blocked = np.pad(
            blocked, self.pad
        ).ravel()  # (h + 2p) * (w + 2p) bool: an obstacle cell in the block

    @property
    def nbytes(self) -> int:
        return self.grid.nbytes + self.free.nbytes + self.near.nbytes + self.blocked.nbytes

    def robots(self, limit: float) -> np.ndarray:
        """Robot cells with a point within `limit` of an obstacle.  # (h, w) bool"""
        return self.free & (self.near <= limit)

    def inside(self, nodes: np.ndarray, limit: float = np.inf) -> np.ndarray:
        """Nodes on a robot cell of this level within `limit` of an obstacle.  # (n, 3) -> (n,)"""
        c, r = nodes[:, 0], nodes[:, 1]
        ok = (c >= 0) & (c < self.w) & (r >= 0) & (r < self.h)
        flat = np.where(ok, r * self.w + c, 0)
        return ok & self.free.ravel().take(flat) & (self.near.ravel().take(flat) <= limit)

    def _offsets(self, headings: np.ndarray, count: int, r: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Flat offsets of the endpoints from a node's own cell, per heading index.  # (U,) -> (U, K) int32"""
        phi = (headings * (2 * np.pi / count) - np.pi)[:, None] + a[None]  # (U, K)
        ox = np.floor(0.5 + r * np.cos(phi) / self.cell)
        oy = np.floor(0.5 + r * np.sin(phi) / self.cell)
        return (oy * self.stride + ox).astype(np.int32)

    def _base(self, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return ((rows + self.pad) * self.stride + cols + self.pad).astype(np.int32)  # (n,) flat

    def score(self, nodes: np.ndarray, r: np.ndarray, a: np.ndarray, count: int, free=None, chunk=1 << 20):
        """Mean score at the endpoints of each node (col, row, heading index of `count`), less
        `free` = (ranges, angles, weight)'s weight times the share of those points in obstacle
        blocks.  # (n, 3) -> (n,)"""
        used, inverse = np.unique(nodes[:, 2], return_inverse=True)
        offsets = self._offsets(used, count, r, a)  # (U, K)
        base = self._base(nodes[:, 0], nodes[:, 1])
        out = np.empty(len(nodes), np.float32)
        per = max(1, chunk // len(r))
        for s in range(0, len(nodes), per):
            gathered = self.flat.take(base[s : s + per, None] + offsets[inverse[s : s + per]])  # (p, K)
            out[s : s + per] = gathered.sum(axis=1, dtype=np.float32)
        out /= len(r)
        if free is not None:
            fr, fa, weight = free
            checks = self._offsets(used, count, fr, fa)  # (U, F)
            per = max(1, chunk // len(fr))
            for s in range(0, len(nodes), per):
                hits = self.blocked.take(base[s : s + per, None] + checks[inverse[s : s + per]])  # (p, F)
                out[s : s + per] -= weight * hits.mean(axis=1)
        return out

    def score_all(
        self, count: int, r: np.ndarray, a: np.ndarray, robots: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean endpoint score of every cell of `robots` (h, w) at every heading index, one ray at a
        time (no (n, K) index array).  # -> (count, P) float32, (P, 2) cells (col, row)"""
        rows, cols = np.nonzero(robots)
        base = self._base(cols, rows)  # (P,)
        offsets = self._offsets(np.arange(count), count, r, a)  # (T, K)
        out = np.zeros((count, len(base)), np.float32)
        for k in range(len(r)):
            out += self.flat.take(offsets[:, k : k + 1] + base[None])  # (T, P)
        return out / len(r), np.column_stack([cols, rows])


def pool_blocks(grid: np.ndarray, factor: int, op) -> np.ndarray:
    """Block reduction by `op` (np.minimum / np.maximum) over factor x factor blocks, edges padded."""
    if factor == 1:
        return grid
    h, w = grid.shape
    ph, pw = -h % factor, -w % factor
    fill = grid.max() if op is np.minimum else grid.min()
    g = np.pad(grid, ((0, ph), (0, pw)), constant_values=fill)
    g = g.reshape(g.shape[0] // factor, factor, g.shape[1] // factor, factor)
    return op.reduce(op.reduce(g, axis=3), axis=1)
