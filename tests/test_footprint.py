"""Robot-radius clearance on the posted grid (diffnav.footprint): the exact check against brute force;
and path repair (diffnav.path_repair), which that check judges."""

import numpy as np
import pytest

from diffnav.footprint import ClearanceMap, segment_square_distance
from diffnav.maps import OccupancyMap
from diffnav.path_repair import path_rest, repair_path
from diffnav.paths import arclength, project, reanchor, remaining

RES = 0.05
ORIGIN = np.array([-1.0, 2.0])


def brute_distance(grid: np.ndarray, path_xy: np.ndarray) -> float:
    """Least distance from the polyline to any obstacle cell's square, by ternary search per
    (segment, cell) pair on the convex t -> dist(p(t), square): independent of the module's formula."""
    rows, cols = np.nonzero(grid)
    lo = ORIGIN + np.stack([cols, rows], 1) * RES  # (K, 2)
    hi = lo + RES
    a, b = path_xy[:-1, None], path_xy[1:, None]  # (S, 1, 2)

    def dist(t):  # (S, K) -> (S, K)
        p = a + t[..., None] * (b - a)
        return np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)

    left, right = np.zeros((len(a), len(lo))), np.ones((len(a), len(lo)))
    for _ in range(60):
        m1, m2 = left + (right - left) / 3, right - (right - left) / 3
        go_right = dist(m1) > dist(m2)
        left, right = np.where(go_right, m1, left), np.where(go_right, right, m2)
    return float(min(dist(left).min(), dist(np.zeros_like(left)).min(), dist(np.ones_like(left)).min()))


def room(rng=None) -> np.ndarray:
    """A 3 m x 5 m room with a block in the middle (passages of 0.45 m above and below it) and, given
    rng, one-cell clutter beside the block, clear of the passages.  # (60, 100)"""
    grid = np.zeros((60, 100), bool)
    grid[0], grid[-1], grid[:, 0], grid[:, -1] = True, True, True, True
    grid[10:50, 45:55] = True
    if rng is not None:
        cells = rng.integers([12, 1], [48, 99], size=(40, 2))
        grid[cells[:, 0], cells[:, 1]] = True
    return grid


def straight(a, b, n=32) -> np.ndarray:
    xy = np.asarray(a) + np.linspace(0.0, 1.0, n)[:, None] * (np.asarray(b) - np.asarray(a))
    return np.concatenate([xy, np.full((n, 1), 0.3)], axis=1)  # (n, 3)


def test_segment_square_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    centers = rng.uniform(-1, 1, size=(200, 2))
    for _ in range(8):
        a, b = rng.uniform(-1.5, 1.5, size=(2, 2))
        t = np.linspace(0.0, 1.0, 5001)[:, None]
        p = a + t * (b - a)  # (T, 2) dense points: their least distance is within |b - a| / 5000 of it
        dense = np.linalg.norm(np.maximum(np.abs(p[:, None] - centers) - 0.1, 0.0), axis=-1).min(axis=0)
        exact = segment_square_distance(a, b, centers, 0.1)
        assert np.all(exact <= dense + 1e-12)
        assert np.all(dense - exact <= np.linalg.norm(b - a) / 5000)
    a, b = rng.uniform(-1.5, 1.5, size=(2, 200, 2))  # segment k against square k
    b[:20, 0] = a[:20, 0]  # some axis-parallel, some points
    b[20:30] = a[20:30]
    pairwise = segment_square_distance(a, b, centers, 0.1)
    one_by_one = [segment_square_distance(a[k], b[k], centers[k : k + 1], 0.1)[0] for k in range(200)]
    np.testing.assert_allclose(pairwise, one_by_one, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_segments_clear_agrees_with_brute_force(seed):
    rng = np.random.default_rng(seed)
    grid = room(rng)
    clearance = ClearanceMap(OccupancyMap(grid, RES, *ORIGIN))
    radius = rng.uniform(0.0, 0.3)
    lo, hi = ORIGIN - 0.3, ORIGIN + [5.3, 3.3]  # some segments leave the map
    p0, p1 = rng.uniform(lo, hi, size=(2, 80, 2))
    p1 = p0 + (p1 - p0) * rng.uniform(0.0, 0.4, size=(80, 1))  # short and long segments
    got = clearance.segments_clear(p0, p1, radius)
    truth = np.array([brute_distance(grid, np.stack([a, b])) for a, b in zip(p0, p1, strict=True)])
    decided = np.abs(truth - radius) > 1e-9  # grazing at exactly the radius: either answer is fine
    np.testing.assert_array_equal(got[decided], (truth >= max(radius, 1e-12))[decided])
    assert 0 < got.sum() < len(got)  # the draw exercises both answers


@pytest.mark.parametrize("seed", range(4))
def test_path_clear_agrees_with_brute_force(seed):
    """Whole paths, most of them near the clutter: stop_early only decides sooner."""
    rng = np.random.default_rng(10 + seed)
    grid = room(rng)
    clearance = ClearanceMap(OccupancyMap(grid, RES, *ORIGIN))
    answers = []
    for _ in range(16):
        radius = rng.uniform(0.0, 0.1)
        xy = np.cumsum(rng.normal(0.0, 0.04, size=(16, 2)), axis=0) + rng.uniform(ORIGIN, ORIGIN + [5, 3])
        truth = brute_distance(grid, xy)
        if abs(truth - radius) > 1e-9:  # grazing at exactly the radius: either answer is fine
            got = clearance.path_clear(np.concatenate([xy, np.zeros((16, 1))], axis=1), radius)
            assert got == (truth >= max(radius, 1e-12))
            answers.append(got)
    assert 0 < sum(answers) < len(answers)  # the draw exercises both answers


def test_the_rest_of_a_path_keeps_its_vertices_and_stays_clear():
    """A path that rounds a post 0.0033 m beyond the radius, a robot a little off it: the rest is
    the robot, the path's vertices past its projection, the end, and as clear as the path; the
    rest resampled at even arclength (what a warm start is given) cuts the arc's corners."""
    grid = np.zeros((60, 100), bool)
    grid[30, 50] = True  # the post: one cell
    clearance = ClearanceMap(OccupancyMap(grid, RES, *ORIGIN))
    post, radius = ORIGIN + (np.array([50, 30]) + 0.5) * RES, 0.15
    turn = np.linspace(np.pi, 0.0, 14)  # over the top of the post
    arc = post + 0.19 * np.stack([np.cos(turn), np.sin(turn)], axis=1)  # (14, 2)
    before, after = (
        np.linspace(arc[0] - [2.0, 0.0], arc[0], 10),
        np.linspace(arc[-1], arc[-1] + [2.0, 0.0], 10),
    )
    xy = np.concatenate([before[:-1], arc, after[1:]])  # (32, 2)
    path = np.concatenate([xy, np.zeros((32, 1))], axis=1)
    assert brute_distance(grid, xy) >= radius + 0.003
    s = arclength(path)
    robot = np.array([np.interp(0.1 * s[-1], s, xy[:, 0]), np.interp(0.1 * s[-1], s, xy[:, 1]) + 0.01, 0.4])
    end = path[-1] + [0.002, -0.001, 0.1]
    rest = path_rest(path, robot, end)
    assert rest.shape == path.shape
    np.testing.assert_allclose(rest[[0, -1]], [robot, end], rtol=0, atol=1e-12)
    ahead = xy[1:-1][s[1:-1] > project(path, robot, s)]  # every vertex past the robot is a pose
    assert len(ahead) > 20 and all(np.abs(rest[:, :2] - v).sum(axis=1).min() < 1e-12 for v in ahead)
    assert brute_distance(grid, rest[:, :2]) >= radius + 0.003
    assert clearance.path_clear(rest, radius)
    resampled = reanchor(remaining(path, robot), robot)
    assert brute_distance(grid, resampled[:, :2]) < radius and not clearance.path_clear(resampled, radius)


def test_free_paths_come_back_unchanged():
    clearance = ClearanceMap(OccupancyMap(room(), RES, *ORIGIN))
    path = straight(ORIGIN + [0.5, 0.25], ORIGIN + [4.5, 0.3])
    assert brute_distance(clearance.grid, path[:, :2]) >= 0.15
    out, ok = repair_path(clearance, path, 0.15)
    assert ok and out is path


@pytest.mark.parametrize("seed", range(5))
def test_repaired_paths_keep_the_radius_by_brute_force(seed):
    rng = np.random.default_rng(seed)
    grid = room(rng)
    clearance = ClearanceMap(OccupancyMap(grid, RES, *ORIGIN))
    radius = 0.15
    free = np.argwhere(clearance.edt > radius + 0.1)  # start and goal cells left and right of the block
    left, right = free[free[:, 1] < 35], free[free[:, 1] > 65]
    a, b = left[rng.integers(len(left))], right[rng.integers(len(right))]
    path = straight(ORIGIN + (a[::-1] + 0.5) * RES, ORIGIN + (b[::-1] + 0.5) * RES)
    assert not clearance.path_clear(path, radius)  # it runs through the block
    out, ok = repair_path(clearance, path, radius)
    assert ok
    assert out.shape == path.shape
    assert brute_distance(grid, out[:, :2]) >= radius - 1e-9
    np.testing.assert_allclose(out[[0, -1]], path[[0, -1]])  # start and goal stay where they were
    steps = np.linalg.norm(np.diff(out[:, :2], axis=0), axis=1)
    heading = np.arctan2(*np.diff(out[:, :2], axis=0)[:, ::-1].T)
    turn = np.abs(np.angle(np.exp(1j * (out[1:-1, 2] - heading[:-1]))))  # heading vs the step out of it
    assert steps.min() > 0 and np.all(turn < np.pi / 2)


def test_impossible_repairs_say_so():
    grid = room()
    grid[:, 45:55] = True  # the block now closes the room off: no way from left to right
    clearance = ClearanceMap(OccupancyMap(grid, RES, *ORIGIN))
    path = straight(ORIGIN + [0.5, 1.5], ORIGIN + [4.5, 1.5])
    out, ok = repair_path(clearance, path, 0.15)
    assert not ok and not clearance.path_clear(out, 0.15)
    start_at_wall = straight(ORIGIN + [0.08, 1.5], ORIGIN + [2.0, 1.5])  # the start itself is too close
    out, ok = repair_path(clearance, start_at_wall, 0.15)
    assert not ok


def test_traversable_cells_are_clear_everywhere_inside():
    rng = np.random.default_rng(3)
    grid = room(rng)
    clearance = ClearanceMap(OccupancyMap(grid, RES, *ORIGIN))
    cells = np.argwhere(clearance.traversable(0.15))
    pick = cells[rng.choice(len(cells), 30, replace=False)]
    corners = ORIGIN + pick[:, ::-1] * RES  # each cell's bottom-left corner
    for corner in corners:  # the cell's diagonal and an edge: both clear of every obstacle square
        assert brute_distance(grid, np.stack([corner, corner + RES, corner + [RES, 0.0]])) >= 0.15


@pytest.mark.parametrize(("coarse_cells", "on_blocks"), [(4096, True), (64, False)])
def test_large_windows_route_on_blocks_then_cells_and_stay_exact(coarse_cells, on_blocks, monkeypatch):
    """A 0.02 m hall split by a wall with one 0.5 m door: the re-plan's window routes on blocks of
    cells first (64 cells: blocks so coarse that the door closes, so the cells are searched);
    either way the repaired path keeps the radius by brute force, through the door."""
    import diffnav.path_repair as path_repair

    monkeypatch.setattr(path_repair, "REPAIR_COARSE_CELLS", coarse_cells)
    routes, coarse_route = [], path_repair._coarse_route

    def recorded(*args):
        routes.append(coarse_route(*args))
        return routes[-1]

    monkeypatch.setattr(path_repair, "_coarse_route", recorded)
    res = 0.02
    grid = np.zeros((300, 400), bool)  # 6 m x 8 m
    grid[0], grid[-1], grid[:, 0], grid[:, -1] = True, True, True, True
    grid[:, 195:205] = True
    grid[180:205, 195:205] = False  # the door, 0.5 m
    occ = OccupancyMap(grid, res, *ORIGIN)
    clearance = ClearanceMap(occ)
    a, b = ORIGIN + [1.0, 1.0], ORIGIN + [7.0, 1.2]
    path = straight(a, b)
    out, ok = repair_path(clearance, path, 0.15)
    assert ok and clearance.path_clear(out, 0.15)
    assert routes and any(r is not None for r in routes) == on_blocks
    rows, cols = np.nonzero(grid)
    near = np.abs(cols - 200) < 30  # the wall around the door: brute force on the cells that matter
    lo = ORIGIN + np.stack([cols[near], rows[near]], 1) * res  # (K, 2)
    p = out[:, :2]
    seg = np.linspace(0, 1, 400)[:, None, None]
    pts = (p[:-1][None] + seg * (p[1:] - p[:-1])[None]).reshape(-1, 2)  # dense points on the path
    gaps = np.linalg.norm(
        np.maximum(np.maximum(lo[None] - pts[:, None], pts[:, None] - (lo[None] + res)), 0), axis=-1
    )
    assert gaps.min() >= 0.15 - 1e-6
    door_y = ORIGIN[1] + np.array([180, 205]) * res
    crossing = pts[np.abs(pts[:, 0] - (ORIGIN[0] + 200 * res)) < res]
    assert np.all((crossing[:, 1] > door_y[0]) & (crossing[:, 1] < door_y[1]))
