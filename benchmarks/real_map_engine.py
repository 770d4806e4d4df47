"""The engine's own localize answer on real maps, with and without the posted-map stage.

Held-out poses on the vendored nav2 maps and held-out indoor worlds (diffnav_eval.real_maps: 64
rays, range_max 12 m, 2 cm noise), localized through the in-process engine; right = within 0.5 m
and 10 degrees. "raster only" switches the native stage off (NATIVE_FACTOR huge).

    .venv/bin/python benchmarks/real_map_engine.py [--poses 6] [--samples 256]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=6, help="poses per map")
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    import diffnav_server.engine.answers as answers
    from diffnav_eval import real_maps
    from diffnav_eval.cli import DEFAULT_MAPS_DIR
    from diffnav_server.engine import Engine

    maps = real_maps.nav2_maps(DEFAULT_MAPS_DIR) + real_maps.indoor_maps()
    native = answers.NATIVE_FACTOR
    with tempfile.TemporaryDirectory() as data:
        engine = Engine.from_dirs(None, Path(data))
        for label, factor in (("raster only", 1e9), ("native", native)):
            answers.NATIVE_FACTOR = factor
            rng = np.random.default_rng(args.seed)
            right, seconds = [], []
            for nm in maps:
                map_id = engine.put_map(nm.occ_map).map_id
                poses = real_maps.native_poses(nm, args.poses, rng)
                scans = real_maps.native_scans(nm, poses, rng)
                for k, (pose, ranges) in enumerate(zip(poses, scans, strict=True)):
                    t = time.perf_counter()
                    answer = engine.localize(map_id, real_maps._engine_scan(ranges), args.samples, 10, seed=k)
                    seconds.append(time.perf_counter() - t)
                    right.append(bool(real_maps.pose_ok(answer.pose.to_array(), pose)))
            print(
                f"{label}: {np.mean(right):.3f} of {len(right)} within 0.5 m / 10 deg; localize p50 "
                f"{1e3 * np.median(seconds):.0f} ms, p90 {1e3 * np.percentile(seconds, 90):.0f} ms"
            )
        engine.close()


if __name__ == "__main__":
    main()
