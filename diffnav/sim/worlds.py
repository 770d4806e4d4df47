"""Worlds in the normalized square [-1, 1]^2: unions of circles and rotated rectangles.

The exact geometry is kept beside the raster so that evaluation can apply the paper's
half-pixel intrusion rule against the true obstacles, not against their pixels.
"""

from dataclasses import dataclass, field

import numpy as np

from diffnav.constants import MAP_SIZE

KINDS = ("circles", "rects", "both", "floor")


@dataclass
class World:
    """Obstacles as exact primitives, float64."""

    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (Kc, 3) cx, cy, r
    # (Kr, 5) cx, cy, half_w, half_h, angle (rad, counter-clockwise)
    rects: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))

    def __post_init__(self):
        self.circles = np.asarray(self.circles, dtype=np.float64).reshape(-1, 3)
        self.rects = np.asarray(self.rects, dtype=np.float64).reshape(-1, 5)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance to the nearest obstacle, negative inside one.  # (..., 2) -> (...)

        The minimum over primitives: exact outside the union and exact in sign inside
        (inside overlapping primitives it is the deepest single-primitive depth).
        """
        points = np.asarray(points, dtype=np.float64)
        flat = points.reshape(-1, 2)  # (P, 2)
        dist = np.full(flat.shape[0], np.inf)
        if len(self.circles):
            c = self.circles
            dx, dy = flat[:, None, 0] - c[:, 0], flat[:, None, 1] - c[:, 1]  # (P, Kc)
            d = np.sqrt(dx**2 + dy**2) - c[:, 2]
            dist = np.minimum(dist, d.min(axis=1))
        if len(self.rects):
            u, v = _rect_local(flat, self.rects)  # (P, Kr) each
            qx = np.abs(u) - self.rects[:, 2]
            qy = np.abs(v) - self.rects[:, 3]
            outside = np.sqrt(np.maximum(qx, 0.0) ** 2 + np.maximum(qy, 0.0) ** 2)
            inside = np.minimum(np.maximum(qx, qy), 0.0)
            dist = np.minimum(dist, (outside + inside).min(axis=1))
        return dist.reshape(points.shape[:-1])


def _rect_local(points: np.ndarray, rects: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates of points in each rectangle's own frame.  # (P, 2), (K, 5) -> 2 x (P, K)"""
    dx = points[:, None, 0] - rects[:, 0]
    dy = points[:, None, 1] - rects[:, 1]
    c, s = np.cos(rects[:, 4]), np.sin(rects[:, 4])
    return c * dx + s * dy, -s * dx + c * dy


def rasterize(world: World, size: int = MAP_SIZE) -> np.ndarray:
    """Occupancy raster: a cell is occupied when its center lies inside an obstacle.  # (size, size) bool

    Separable per-primitive inside tests (no distances), cheap enough to call per training step.
    """
    coords = -1.0 + (np.arange(size) + 0.5) * (2.0 / size)
    xs, ys = coords[None, None, :], coords[None, :, None]  # (1, 1, W), (1, H, 1)
    occ = np.zeros((size, size), dtype=bool)
    if len(world.circles):
        cx, cy, r = (world.circles[:, k, None, None] for k in range(3))  # (Kc, 1, 1) each
        occ |= ((xs - cx) ** 2 + (ys - cy) ** 2 < r**2).any(axis=0)
    if len(world.rects):
        cx, cy, half_w, half_h, angle = (world.rects[:, k, None, None] for k in range(5))  # (Kr, 1, 1) each
        c, s = np.cos(angle), np.sin(angle)
        dx, dy = xs - cx, ys - cy
        u, v = c * dx + s * dy, c * dy - s * dx  # (Kr, H, W)
        occ |= ((np.abs(u) < half_w) & (np.abs(v) < half_h)).any(axis=0)
    return occ


def _random_circles(rng: np.random.Generator, count: int) -> np.ndarray:
    """Circles anywhere in the square (the paper's training family).  # (count, 3)"""
    centers = rng.uniform(-1.0, 1.0, size=(count, 2))
    radii = rng.uniform(0.06, 0.25, size=(count, 1))
    return np.concatenate([centers, radii], axis=1)


def _random_rects(rng: np.random.Generator, count: int) -> np.ndarray:
    """Rotated rectangles of about the circles' size (out of distribution).  # (count, 5)"""
    centers = rng.uniform(-1.0, 1.0, size=(count, 2))
    half = rng.uniform(0.04, 0.22, size=(count, 2))
    angles = rng.uniform(-np.pi, np.pi, size=(count, 1))
    return np.concatenate([centers, half, angles], axis=1)


def sample_world(kind: str, rng: np.random.Generator) -> World:
    """A random world of one family: circles | rects | both | floor."""
    if kind not in KINDS:
        raise ValueError(f"unknown world kind {kind!r}; expected one of {', '.join(KINDS)}")
    if kind == "floor":
        from diffnav.sim.floorplan import sample_floorplan

        return sample_floorplan(rng)
    count = int(rng.integers(5, 16))
    if kind == "circles":
        return World(circles=_random_circles(rng, count))
    if kind == "rects":
        return World(rects=_random_rects(rng, count))
    # both: each obstacle's class is drawn with equal probability, as in the paper.
    num_circles = int(rng.binomial(count, 0.5))
    return World(circles=_random_circles(rng, num_circles), rects=_random_rects(rng, count - num_circles))
