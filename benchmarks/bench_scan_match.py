"""Native branch and bound: plain, seeded with the true pose (the best a proposal can do), seeded
with heading blocks (heading_levels 5), and on a coarser max-pooled copy of the map followed by
a native refinement; nodes scored and seconds.

    .venv/bin/python benchmarks/bench_scan_match.py [--poses 6] [--coarse 5 (0: skip)]

Maps: depot and smoothers_world (maps/nav2) and the held-out indoor world 900002 at 0.05 m,
and two 30 m indoor worlds at 0.02 m for the coarse variant (`--coarse` = pooling factor).
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from diffnav_eval import native_maps as R  # noqa: E402

from diffnav.maps import OccupancyMap  # noqa: E402
from diffnav.metric_scan import metric_scan_points  # noqa: E402
from diffnav.scan_match import NativeMatcherConfig, NativeScanMatcher  # noqa: E402


def pool(grid: np.ndarray, f: int) -> np.ndarray:
    """Any-True over f x f blocks (the grid padded up to whole blocks).  # (H, W) -> (H/f, W/f)"""
    h, w = -(-grid.shape[0] // f), -(-grid.shape[1] // f)
    padded = np.zeros((h * f, w * f), bool)
    padded[: grid.shape[0], : grid.shape[1]] = grid
    return padded.reshape(h, f, w, f).any(axis=(1, 3))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--poses", type=int, default=6)
    parser.add_argument("--coarse", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    maps = [m for m in R.nav2_maps(ROOT / "maps" / "nav2") if m.name in ("depot", "smoothers_world")]
    maps += R.indoor_maps((900002,))
    print("map | plain s (nodes) | seeded with the truth s (nodes) | the same, heading_levels 5")
    for nm in maps:
        matcher = NativeScanMatcher(nm.occ_map, free=nm.free)
        blocks = NativeScanMatcher(nm.occ_map, NativeMatcherConfig(heading_levels=5), nm.free)
        poses = R.native_poses(nm, args.poses, rng)
        for pose, ranges in zip(poses, R.native_scans(nm, poses, rng), strict=True):
            plain = matcher.match(ranges, R.SCAN_ANGLES, R.RANGE_MAX)
            seeded = matcher.match(ranges, R.SCAN_ANGLES, R.RANGE_MAX, seeds=pose[None])
            blocked = blocks.match(ranges, R.SCAN_ANGLES, R.RANGE_MAX, seeds=pose[None])
            assert abs(plain.score - seeded.score) < 1e-9 and abs(plain.score - blocked.score) < 1e-9
            runs = (f"{r.seconds:.3f} ({r.nodes_scored})" for r in (plain, seeded, blocked))
            print(f"{nm.name} | " + " | ".join(runs))
    if not args.coarse:
        return
    print(f"\ncoarse x{args.coarse} then native refinement, 30 m worlds at 0.02 m:")
    for nm in R.indoor_maps(R.INDOOR_SEEDS[:2], 0.02, (30.0, 30.0)):
        m = nm.occ_map
        coarse = OccupancyMap(pool(m.grid, args.coarse), m.resolution * args.coarse, m.origin_x, m.origin_y)
        matcher = NativeScanMatcher(coarse, free=pool(nm.free, args.coarse))
        poses = R.native_poses(nm, args.poses, rng)
        ok, seconds = [], []
        for pose, ranges in zip(poses, R.native_scans(nm, poses, rng), strict=True):
            t = time.perf_counter()
            found = matcher.match(ranges, R.SCAN_ANGLES, R.RANGE_MAX).pose
            refined, _ = nm.scan_model.refine(
                found[None], metric_scan_points(ranges, R.SCAN_ANGLES, R.RANGE_MAX)
            )
            seconds.append(time.perf_counter() - t)
            ok.append(bool(R.pose_ok(refined[0], pose)))
        print(
            f"{nm.name}: right {np.mean(ok):.0%}, p50 {np.median(seconds):.2f} s, max {np.max(seconds):.2f} s"
        )


if __name__ == "__main__":
    main()
