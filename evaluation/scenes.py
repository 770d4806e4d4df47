"""Hand-built maps whose global localization has several true answers (the paper's Fig. 7).

Every wall and box edge lies on a pixel edge, so the raster inherits the world's symmetry
exactly (the cell centers of a 64 x 64 grid are symmetric under 90 degree rotations about
the origin and under whole-pixel translations) and the scan at every mode is the same.
Each scene lists its true modes: the images of the true pose under the map's symmetries.
"""

from dataclasses import dataclass

import numpy as np

from diffnav.constants import CELL
from diffnav.metrics import localization_ok
from diffnav.se2 import wrap_angle
from diffnav.sim.worlds import World, rasterize

WALL = 3 * CELL  # wall thickness: three pixels, so no ray slips between diagonal cells


@dataclass
class AmbiguousScene:
    name: str
    world: World
    occupancy: np.ndarray  # (64, 64) bool
    pose: np.ndarray  # (3,) the true pose
    modes: np.ndarray  # (M, 3) every pose with the same scan, the true pose first


def _room_walls(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """Four walls closing the interior [x0, x1] x [y0, y1] from outside.  # (4, 5)"""
    cx, cy, hw, hh, t = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2, WALL / 2
    return np.array(
        [
            [cx, y0 - t, hw + WALL, t, 0.0],
            [cx, y1 + t, hw + WALL, t, 0.0],
            [x0 - t, cy, t, hh, 0.0],
            [x1 + t, cy, t, hh, 0.0],
        ]
    )


def _rotations(pose: np.ndarray, count: int) -> np.ndarray:
    """The pose rotated about the origin by k * 2 pi / count, k = 0..count-1.  # (count, 3)"""
    k = np.arange(count) * 2.0 * np.pi / count
    c, s = np.cos(k), np.sin(k)
    x, y = c * pose[0] - s * pose[1], s * pose[0] + c * pose[1]
    return np.stack([x, y, wrap_angle(pose[2] + k)], axis=1)


def _scene(name: str, world: World, pose, modes) -> AmbiguousScene:
    return AmbiguousScene(name, world, rasterize(world), np.asarray(pose, float), np.asarray(modes, float))


def square_room() -> AmbiguousScene:
    """An empty square room: four modes, 90 degrees apart about its center."""
    pose = np.array([0.3, -0.2, 0.0])
    world = World(rects=_room_walls(-0.75, -0.75, 0.75, 0.75))
    return _scene("square room", world, pose, _rotations(pose, 4))


def corridor() -> AmbiguousScene:
    """A closed corridor: two modes, the pose and its half-turn about the corridor's center."""
    pose = np.array([0.4, 0.03, 0.0])
    world = World(rects=_room_walls(-0.875, -0.125, 0.875, 0.125))
    return _scene("corridor", world, pose, _rotations(pose, 2))


def _identical_rooms(centres, half_x: float, half_y: float, box) -> World:
    """Closed rooms of one size centred at x = each of `centres` (y = 0), each with the same box
    (x offset from its centre, y, half width, half height), pixel-aligned."""
    dx, y, hw, hh = box
    walls = [_room_walls(cx - half_x, -half_y, cx + half_x, half_y) for cx in centres]
    boxes = np.array([[cx + dx, y, hw, hh, 0.0] for cx in centres])
    return World(rects=np.concatenate(walls + [boxes]))


def two_rooms() -> AmbiguousScene:
    """Two identical closed rooms side by side, each with a box in one corner: two modes, a room apart."""
    shift = 1.0  # 32 pixels between the rooms' centers
    world = _identical_rooms((-shift / 2, shift / 2), 0.375, 0.5, (0.1875, 0.28125, 0.09375, 0.0625))
    pose = np.array([-shift / 2 - 0.1, -0.15, 0.0])
    return _scene("two rooms", world, pose, [pose, pose + [shift, 0.0, 0.0]])


def three_rooms() -> AmbiguousScene:
    """Three identical closed rooms in a row, each with a box in one corner: three modes, a room apart."""
    step = 0.625  # 20 pixels between the rooms' centers
    world = _identical_rooms((-step, 0.0, step), 0.25, 0.40625, (-0.125, -0.25, 0.0625, 0.0625))
    pose = np.array([-step + 0.1, 0.1, 0.5])
    return _scene("three rooms", world, pose, [pose + [dx, 0.0, 0.0] for dx in (0.0, step, 2 * step)])


def long_room() -> AmbiguousScene:
    """An empty room twice as long as it is wide: two modes, the pose and its half-turn."""
    pose = np.array([0.3, 0.2, 1.0])
    world = World(rects=_room_walls(-0.8125, -0.40625, 0.8125, 0.40625))
    return _scene("long room", world, pose, _rotations(pose, 2))


def asymmetric_room() -> AmbiguousScene:
    """A control: a room with obstacles placed without symmetry, so exactly one mode."""
    rects = np.concatenate(
        [
            _room_walls(-0.75, -0.75, 0.75, 0.75),
            [[-0.40625, -0.34375, 0.15625, 0.09375, 0.0], [0.46875, -0.4375, 0.0625, 0.1875, 0.0]],
        ]
    )
    world = World(circles=[[0.35, 0.3, 0.12]], rects=rects)
    pose = np.array([-0.2, 0.25, 0.0])
    return _scene("asymmetric room", world, pose, [pose])


def ambiguous_scenes() -> list[AmbiguousScene]:
    return [two_rooms(), three_rooms(), square_room(), long_room(), corridor(), asymmetric_room()]


def within_tolerance(samples: np.ndarray, modes: np.ndarray, tol: float) -> np.ndarray:
    """Whether sample s localizes mode m within tol (diffnav.metrics' rule).  # (S, 3), (M, 3) -> (M, S)"""
    samples = np.asarray(samples, dtype=np.float64).reshape(-1, 3)
    modes = np.asarray(modes, dtype=np.float64).reshape(-1, 3)
    return localization_ok(samples[None], modes[:, None], tol)


def mode_coverage(samples: np.ndarray, modes: np.ndarray, tol: float) -> dict:
    """Fraction of the true modes hit by at least one sample, and of samples on some mode."""
    near = within_tolerance(samples, modes, tol)  # (M, S)
    hits = near.sum(axis=1)  # (M,)
    return {
        "modes": len(hits),
        "modes_hit": int((hits > 0).sum()),
        "fraction_modes_hit": float((hits > 0).mean()),
        "fraction_samples_on_a_mode": float(near.any(axis=0).mean()) if near.shape[1] else 0.0,
        "samples_per_mode": hits.tolist(),
    }
