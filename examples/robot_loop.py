"""A simulated robot driving itself to a goal through a running diffnav server's gRPC stream.

What a robot process does with diffnav, in ~100 lines you can copy:

1. post its map once (here a 6.4 m room with round obstacles, 0.1 m cells);
2. open a replanning session with its first LIDAR scan and the goal: global localization and
   the first path in one answer;
3. loop: follow the path a little (here: `--speed` m toward the point `--lookahead` m ahead),
   report the motion as odometry with the next scan, get the next path; stop when the session
   says `arrived`. The session tracks the robot, relocalizes it when the scan stops fitting
   (`relocalized`), and never sends it back over what it already drove.

Run the server (`make serve`), then:

    .venv/bin/python examples/robot_loop.py --out robot_loop.png

It prints one line per replan and writes a PNG of the true and estimated trajectories
(matplotlib: `pip install matplotlib`). `--token` and `--ca-file` reach a server started with
--auth-token-file / --tls-cert.
"""

import argparse
import math

import numpy as np
from diffnav_client import DiffnavClient, Odometry, Pose
from diffnav_client.maps import cast_scan, occupancy_grid

RESOLUTION = 0.1  # meters per cell
SIZE = 64  # cells a side


def room(seed: int) -> np.ndarray:
    """A square room with a few round obstacles, like the bundled models' training worlds.  # (H, W) bool"""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    grid = np.zeros((SIZE, SIZE), bool)
    for _ in range(6):
        cx, cy, r = rng.uniform(12, 52), rng.uniform(12, 52), rng.uniform(3, 6)
        grid |= (cols - cx) ** 2 + (rows - cy) ** 2 <= r**2
    return grid


def free_pose(grid: np.ndarray, rng: np.random.Generator, near=None) -> np.ndarray:
    """A pose at least 0.4 m from every obstacle (and, with `near`, at least 3 m from it)."""
    while True:
        x, y = rng.uniform(0.5, SIZE * RESOLUTION - 0.5, 2)
        r, c = np.nonzero(grid)
        clear = np.min(np.hypot((c + 0.5) * RESOLUTION - x, (r + 0.5) * RESOLUTION - y)) > 0.4
        if clear and (near is None or math.hypot(x - near[0], y - near[1]) > 3.0):
            return np.array([x, y, rng.uniform(-math.pi, math.pi)])


def command(path: list[Pose], speed: float, lookahead: float) -> np.ndarray:
    """The motion, in the robot's frame, to the path's point `speed` ahead, facing `lookahead` beyond."""
    xy = np.array([[p.x, p.y] for p in path])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    at = lambda d: np.array([np.interp(min(d, s[-1]), s, xy[:, k]) for k in (0, 1)])  # noqa: E731
    target, aim = at(speed), at(speed + lookahead)
    heading = math.atan2(*(aim - target)[::-1]) if np.hypot(*(aim - target)) > 1e-9 else path[-1].theta
    me = path[0]
    dx, dy = target[0] - me.x, target[1] - me.y
    c, s_ = math.cos(me.theta), math.sin(me.theta)
    turn = (heading - me.theta + math.pi) % (2 * math.pi) - math.pi
    return np.array([c * dx + s_ * dy, -s_ * dx + c * dy, turn])


def move(pose: np.ndarray, motion: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array(
        [
            pose[0] + c * motion[0] - s * motion[1],
            pose[1] + s * motion[0] + c * motion[1],
            pose[2] + motion[2],
        ]
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grpc", default="127.0.0.1:50051", help="the server's gRPC address")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--speed", type=float, default=0.1, help="meters driven per replan")
    p.add_argument(
        "--lookahead", type=float, default=0.2, help="meters beyond the target the heading aims at"
    )
    p.add_argument("--max-replans", type=int, default=400)
    p.add_argument("--out", default="robot_loop.png", help="PNG of the run ('' for none)")
    p.add_argument("--token")
    p.add_argument("--ca-file")
    args = p.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    grid = room(args.seed)
    true = free_pose(grid, rng)
    goal = free_pose(grid, rng, near=true)
    client = DiffnavClient(args.grpc, transport="grpc", token=args.token, ca_file=args.ca_file)
    map_id = client.put_map(occupancy_grid(grid, RESOLUTION)).map_id

    def scan(pose):  # the robot's LIDAR: 64 rays, 1 cm noise
        return [None if r is None else r + rng.normal(0, 0.01) for r in cast_scan(grid, RESOLUTION, pose)]

    trues, estimates, relocalized = [true], [], 0
    with client.replan_session(map_id, Pose(*goal), scan(true)) as session:
        answer = session.initial
        togo = answer.distance_to_goal
        print(f"opened: start {answer.start}, confidence {answer.confidence:.2f}, {togo:.2f} m to go")
        for step in range(args.max_replans):
            estimates.append([answer.start.x, answer.start.y])
            if answer.arrived:
                break
            motion = command(answer.path, args.speed, args.lookahead)
            true = move(true, motion * (1 + rng.normal(0, 0.05, 3)))  # the wheels slip a little
            trues.append(true)
            answer = session.replan(scan(true), Odometry(*motion))
            relocalized += answer.relocalized
            error = math.hypot(answer.start.x - true[0], answer.start.y - true[1])
            print(
                f"{step:3d}: estimate error {error:.3f} m, {answer.distance_to_goal:.2f} m to go, "
                f"confidence {answer.confidence:.2f}" + (", relocalized" if answer.relocalized else "")
            )
    miss = math.hypot(true[0] - goal[0], true[1] - goal[1])
    outcome = "arrived" if answer.arrived else "gave up"
    print(f"{outcome} after {len(trues) - 1} replans, {miss:.3f} m from the goal, relocalized {relocalized}x")
    if args.out:
        draw(args.out, grid, np.array(trues), np.array(estimates), goal)
        print(f"wrote {args.out}")
    return 0 if answer.arrived else 1


def draw(out: str, grid: np.ndarray, trues: np.ndarray, estimates: np.ndarray, goal: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5))
    side = SIZE * RESOLUTION
    ax.imshow(grid, origin="lower", extent=(0, side, 0, side), cmap="Blues", vmax=1.6)
    ax.plot(*trues[:, :2].T, color="#ff7f0e", lw=2, label="true trajectory")
    ax.plot(*estimates.T, "--", color="#17becf", lw=1.3, label="diffnav's estimate")
    ax.scatter(*trues[0, :2], color="#d62728", zorder=5, label="start")
    ax.scatter(*goal[:2], marker="*", s=160, color="#2ca02c", zorder=5, label="goal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
