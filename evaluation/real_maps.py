"""Real nav2 maps, evaluated two ways: at the models' 64 x 64 raster through the map_server path
(diffnav_eval.raster_real_maps, the report's section) and at the maps' own resolution through
the engine (diffnav_eval.native_maps: the worlds, poses and scans; diffnav_eval.native_eval:
the runs).

This module is the entry point, `python -m diffnav_eval.real_maps --out FILE.json`, and keeps
the names callers import from here.
"""

from pathlib import Path

import numpy as np
from diffnav_eval.native_eval import localize_native, markdown, plan_native
from diffnav_eval.native_maps import INDOOR_SEEDS, POSE_MARGIN, indoor_maps, native_poses, nav2_maps
from diffnav_eval.raster_real_maps import POSE_CLEARANCE, load_real_map, run_real_maps, sample_poses

__all__ = [
    "POSE_CLEARANCE",
    "POSE_MARGIN",
    "indoor_maps",
    "load_real_map",
    "localize_native",
    "main",
    "native_poses",
    "nav2_maps",
    "plan_native",
    "run_real_maps",
    "sample_poses",
]


def main() -> None:
    """python -m diffnav_eval.real_maps --out FILE.json: the native-resolution evaluation."""
    import argparse
    import json
    import tempfile

    from diffnav_eval.cli import DEFAULT_MAPS_DIR
    from diffnav_server.engine import Engine

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--models-dir", type=Path, default=Path("models"))
    parser.add_argument("--maps-dir", type=Path, default=DEFAULT_MAPS_DIR)
    parser.add_argument("--poses", type=int, default=24)
    parser.add_argument("--plans", type=int, default=12)
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--parts", default="localize,plan")
    parser.add_argument("--maps", default="nav2,indoor", help="nav2 and/or indoor")
    parser.add_argument("--indoor-resolution", type=float, default=0.05)
    parser.add_argument(
        "--indoor-size", type=float, default=None, help="square indoor worlds of this side (m)"
    )
    parser.add_argument("--indoor-count", type=int, default=len(INDOOR_SEEDS))
    parser.add_argument("--heading-levels", type=int, default=0, help="the seeded search's heading blocks")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    size = None if args.indoor_size is None else (args.indoor_size, args.indoor_size)
    seeds = INDOOR_SEEDS[0] + np.arange(args.indoor_count)
    maps = (nav2_maps(args.maps_dir) if "nav2" in args.maps else []) + (
        indoor_maps(seeds, args.indoor_resolution, size) if "indoor" in args.maps else []
    )
    results: dict = {"args": {k: str(v) for k, v in vars(args).items()}}
    with tempfile.TemporaryDirectory() as data_dir:
        engine = Engine.from_dirs(args.models_dir, Path(data_dir), batching=False)
        if "localize" in args.parts:
            results["localize"] = localize_native(
                engine, maps, args.poses, rng, args.samples, heading_levels=args.heading_levels
            )
        if "plan" in args.parts:
            results["plan"] = plan_native(engine, maps, args.plans, rng)
        engine.close()
    args.out.write_text(json.dumps(results, indent=1))
    print(markdown(results))


if __name__ == "__main__":
    main()
