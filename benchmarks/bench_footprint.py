"""Robot-radius clearance on a 4096 x 4096 map at 0.02 m (the contract's largest): per-map setup,
one path check, one repair.

    .venv/bin/python benchmarks/bench_footprint.py [--paths 200]

The map: outer walls and 400 random boxes (0.1-4 m). Paths: 32 poses on straight lines between
random points (most cross a box: the "blocked" figure), the clear ones, and the clear ones
moved next to a wall so the exact phase runs (a path that hugs a box at 0.16 m for 4 m).
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from diffnav.footprint import ClearanceMap  # noqa: E402
from diffnav.maps import OccupancyMap  # noqa: E402
from diffnav.path_repair import repair_path  # noqa: E402

RADIUS = 0.15


def ms(values) -> str:
    return f"p50 {1e3 * np.median(values):.2f} ms, max {1e3 * np.max(values):.2f} ms (n={len(values)})"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--paths", type=int, default=200)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n, res = 4096, 0.02
    grid = np.zeros((n, n), bool)
    grid[:3], grid[-3:], grid[:, :3], grid[:, -3:] = True, True, True, True
    for _ in range(400):
        r, c = rng.integers(0, n - 200, 2)
        h, w = rng.integers(5, 200, 2)
        grid[r : r + h, c : c + w] = True
    t0 = time.perf_counter()
    clearance = ClearanceMap(OccupancyMap(grid, res, 0.0, 0.0))
    t1 = time.perf_counter()
    clearance.path_clear(np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]]), RADIUS)
    print(f"setup: distance transform {t1 - t0:.2f} s, {clearance.nbytes / 2**20:.0f} MiB")
    clear, blocked, hug, repairs, repaired = [], [], [], [], 0
    for _ in range(args.paths):
        a, b = rng.uniform(1, 80, 2), rng.uniform(1, 80, 2)
        path = np.concatenate([a + np.linspace(0, 1, 32)[:, None] * (b - a), np.zeros((32, 1))], axis=1)
        t = time.perf_counter()
        ok = clearance.path_clear(path, RADIUS)
        (clear if ok else blocked).append(time.perf_counter() - t)
        if len(repairs) < 50 and not ok:
            t = time.perf_counter()
            _, fixed = repair_path(clearance, path, RADIUS)
            repairs.append(time.perf_counter() - t)
            repaired += fixed
    rows, cols = np.nonzero(grid[200:-200, 200:-200] & ~np.roll(grid[200:-200, 200:-200], -1, axis=0))
    for r, c in zip(rows[:: max(1, len(rows) // 50)], cols[:: max(1, len(rows) // 50)], strict=True):
        y = (r + 200 + 1) * res + RADIUS + 0.01  # just above a box's top edge
        x = (c + 200) * res + np.linspace(-2.0, 2.0, 32)
        path = np.stack([x, np.full(32, y), np.zeros(32)], axis=1)
        t = time.perf_counter()
        clearance.path_clear(path, RADIUS)
        hug.append(time.perf_counter() - t)
    print(f"check, clear path: {ms(clear)}")
    print(f"check, blocked path: {ms(blocked)}")
    print(f"check, path along a wall at {RADIUS + 0.01:.2f} m: {ms(hug)}")
    print(f"repair of blocked paths: {ms(repairs)}; collision-free after repair: {repaired}/{len(repairs)}")


if __name__ == "__main__":
    main()
