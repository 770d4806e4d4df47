"""Writes demo.json, the console's demo scene (`/console?demo=1`): a circles world of the kind the
bundled models were trained on, as a 64 x 64 OccupancyGrid of 5 cm cells, with a robot pose and a
goal that the bundled models localize and plan well (checked here on the in-process engine).

Run from the repository root: `.venv/bin/python server/console/make_demo.py` (not shipped: the
package carries only demo.json).
"""

import json
import math
import tempfile
from pathlib import Path

import numpy as np
from diffnav_server.engine import Engine, Pose, Scan

from diffnav.maps import from_occupancy_grid
from diffnav.sim.lidar import raycast
from diffnav.sim.scenario import sample_scenario

RESOLUTION = 0.05  # meters per cell: the 64-cell square is 3.2 m a side
HALF = 32 * RESOLUTION  # normalized -> metric scale (the map is centered on the origin)
OUT = Path(__file__).resolve().parent / "demo.json"
MODELS = Path(__file__).resolve().parents[2] / "models"
MIN_TRAVEL = 1.8  # meters between pose and goal: a path worth looking at


def metric(pose: np.ndarray) -> dict:
    return {
        "x": round(float(pose[0]) * HALF, 4),
        "y": round(float(pose[1]) * HALF, 4),
        "theta": round(float(pose[2]), 4),
    }


def grid_map(occ: np.ndarray) -> dict:
    """The raster (row 0 at the bottom, as OccupancyGrid) in the contract's grid form."""
    return {
        "width": 64,
        "height": 64,
        "resolution": RESOLUTION,
        "origin": {"x": -HALF, "y": -HALF, "theta": 0.0},
        "data": [100 if c else 0 for c in occ.reshape(-1)],
    }


def works(engine: Engine, scene: dict) -> bool:
    """Localize right (within 2% of the side) for 4 seeds and a collision-free plan to the goal."""
    m = scene["map"]
    occ = from_occupancy_grid(
        m["width"], m["height"], m["resolution"], m["origin"]["x"], m["origin"]["y"], m["data"], 0.0
    )
    map_id = engine.put_map(occ).map_id
    pose, goal = scene["pose"], scene["goal"]
    ranges = (
        raycast(
            np.array(m["data"]).reshape(64, 64) >= 50,
            np.array([pose["x"] / HALF, pose["y"] / HALF, pose["theta"]]),
        )
        * HALF
    )  # (64,)
    scan = Scan(ranges=np.where(np.isinf(ranges), np.nan, ranges))
    tol = 0.02 * 2 * HALF
    for seed in range(4):
        est = engine.localize(map_id, scan, num_samples=256, steps=10, seed=seed).pose
        dtheta = abs(math.remainder(est.theta - pose["theta"], 2 * math.pi))
        if abs(est.x - pose["x"]) > tol or abs(est.y - pose["y"]) > tol or dtheta > 0.02 * 2 * math.pi:
            return False
    plan = engine.plan(map_id, scan, Pose(**goal), seed=0)
    end = plan.path[-1]
    return plan.collision_free and math.hypot(end.x - goal["x"], end.y - goal["y"]) < tol


def main() -> None:
    rng = np.random.default_rng(7)
    with tempfile.TemporaryDirectory() as data:
        engine = Engine.from_dirs(MODELS, Path(data))
        while True:
            s = sample_scenario("circles", rng)
            if s is None or np.hypot(*(s.goal[:2] - s.start[:2])) * HALF < MIN_TRAVEL:
                continue
            scene = {
                "name": "demo: circles world (the bundled models' training family)",
                "map": grid_map(s.occupancy),
                "pose": metric(s.start),
                "goal": metric(s.goal),
            }
            if works(engine, scene):
                break
        engine.close()
    OUT.write_text(json.dumps(scene, separators=(",", ":")) + "\n")
    print(f"wrote {OUT}: pose {scene['pose']} goal {scene['goal']}")


if __name__ == "__main__":
    main()
