"""Procedural floorplans: rooms, corridors, doors and furniture in the normalized square.

The square is split recursively (binary space partition); each split is a wall with a door,
or a corridor between two walls with a door into each side, so every room is reachable.
Walls are thin axis-aligned rectangles, thicker than a pixel so that the raster has no
diagonal leaks for rays; furniture is small rectangles and circles that keep clear of doors.
"""

from dataclasses import dataclass, field

import numpy as np

from diffnav.sim.worlds import World

WALL = 0.05  # wall thickness (1.6 pixels: every raster row/column across a wall has an occupied center)
OUTER = 0.96  # outer walls run along x, y = +-OUTER
MIN_ROOM = 0.45  # rooms are not split below this side length
DOOR = (0.22, 0.32)  # door width range
CORRIDOR = (0.24, 0.32)  # corridor width range
CORRIDOR_PROB = 0.35  # chance that a split of a large region is a corridor
MAX_DEPTH = 3  # recursion depth of the partition
FURNITURE = (0, 3)  # furniture pieces per room (inclusive range)


@dataclass
class _Plan:
    """Walls, doors and rooms collected while partitioning."""

    walls: list = field(default_factory=list)  # (x0, y0, x1, y1) axis-aligned wall boxes
    doors: list = field(default_factory=list)  # (x, y, width) door centers
    rooms: list = field(default_factory=list)  # (x0, y0, x1, y1) leaf regions


def _wall_with_door(
    plan: _Plan, rng: np.random.Generator, axis: int, pos: float, lo: float, hi: float
) -> None:
    """A wall across a region at coordinate `pos` of `axis` (0: x = pos, 1: y = pos), spanning lo..hi."""
    width = rng.uniform(*DOOR)
    center = rng.uniform(lo + width / 2 + WALL, hi - width / 2 - WALL)
    for a, b in ((lo, center - width / 2), (center + width / 2, hi)):
        if axis == 0:
            plan.walls.append((pos - WALL / 2, a, pos + WALL / 2, b))
        else:
            plan.walls.append((a, pos - WALL / 2, b, pos + WALL / 2))
    plan.doors.append((pos, center, width) if axis == 0 else (center, pos, width))


def _blocks_door(plan: _Plan, axis: int, pos: float, lo: float, hi: float) -> bool:
    """Would a wall at `pos` end in (or run through) an existing door?"""
    for x, y, width in plan.doors:
        along, across = (x, y) if axis == 0 else (y, x)
        if abs(along - pos) < width / 2 + WALL and lo - WALL <= across <= hi + WALL:
            return True
    return False


def _split(plan: _Plan, rng: np.random.Generator, box: tuple, depth: int) -> None:
    """Partition `box` recursively; leaves become rooms."""
    x0, y0, x1, y1 = box
    axis = 0 if x1 - x0 >= y1 - y0 else 1  # split the longer side
    lo, hi = (x0, x1) if axis == 0 else (y0, y1)
    side_lo, side_hi = (y0, y1) if axis == 0 else (x0, x1)
    corridor = hi - lo > 2 * MIN_ROOM + CORRIDOR[1] and rng.random() < CORRIDOR_PROB
    gap = rng.uniform(*CORRIDOR) if corridor else 0.0
    if depth >= MAX_DEPTH or hi - lo < 2 * MIN_ROOM + gap:
        plan.rooms.append(box)
        return
    for _ in range(10):
        pos = rng.uniform(lo + MIN_ROOM + gap / 2, hi - MIN_ROOM - gap / 2)
        cuts = (pos - gap / 2, pos + gap / 2) if corridor else (pos,)
        if not any(_blocks_door(plan, axis, cut, side_lo, side_hi) for cut in cuts):
            break
    else:
        plan.rooms.append(box)
        return
    for cut in cuts:
        _wall_with_door(plan, rng, axis, cut, side_lo, side_hi)
    first, second = (lo, cuts[0]), (cuts[-1], hi)
    for a, b in (first, second):
        child = (a, y0, b, y1) if axis == 0 else (x0, a, x1, b)
        _split(plan, rng, child, depth + 1)


def _furniture(plan: _Plan, rng: np.random.Generator) -> tuple[list, list]:
    """Small obstacles inside rooms, away from walls and doors."""
    circles, rects = [], []
    margin = WALL + 0.08
    for x0, y0, x1, y1 in plan.rooms:
        for _ in range(int(rng.integers(FURNITURE[0], FURNITURE[1] + 1))):
            size = rng.uniform(0.04, 0.12, size=2)
            if x1 - x0 < 2 * (margin + size.max()) or y1 - y0 < 2 * (margin + size.max()):
                continue
            cx = rng.uniform(x0 + margin + size.max(), x1 - margin - size.max())
            cy = rng.uniform(y0 + margin + size.max(), y1 - margin - size.max())
            if any(np.hypot(cx - x, cy - y) < w / 2 + size.max() + 0.15 for x, y, w in plan.doors):
                continue
            if rng.random() < 0.5:
                circles.append((cx, cy, size[0]))
            else:
                rects.append((cx, cy, size[0], size[1], rng.uniform(-np.pi, np.pi)))
    return circles, rects


def sample_floorplan(rng: np.random.Generator) -> World:
    """A random floorplan World (kind "floor")."""
    plan = _Plan()
    inner = OUTER - WALL / 2
    _split(plan, rng, (-inner, -inner, inner, inner), 0)
    outer = [
        (-OUTER - WALL / 2, -OUTER - WALL / 2, OUTER + WALL / 2, -OUTER + WALL / 2),
        (-OUTER - WALL / 2, OUTER - WALL / 2, OUTER + WALL / 2, OUTER + WALL / 2),
        (-OUTER - WALL / 2, -OUTER - WALL / 2, -OUTER + WALL / 2, OUTER + WALL / 2),
        (OUTER - WALL / 2, -OUTER - WALL / 2, OUTER + WALL / 2, OUTER + WALL / 2),
    ]
    boxes = np.array(plan.walls + outer, dtype=np.float64)  # (K, 4) x0, y0, x1, y1
    walls = np.stack(
        [
            (boxes[:, 0] + boxes[:, 2]) / 2,
            (boxes[:, 1] + boxes[:, 3]) / 2,
            (boxes[:, 2] - boxes[:, 0]) / 2,
            (boxes[:, 3] - boxes[:, 1]) / 2,
            np.zeros(len(boxes)),
        ],
        axis=1,
    )
    circles, rects = _furniture(plan, rng)
    rects = np.concatenate([walls, np.array(rects, dtype=np.float64).reshape(-1, 5)])
    return World(circles=np.array(circles, dtype=np.float64).reshape(-1, 3), rects=rects)
