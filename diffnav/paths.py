"""Path geometry for replanning: re-anchoring, progress along a path, arclength resampling.

A robot that replans drives part of its last path between calls. The warm start keeps what
is left: the path is cut at the robot's projection onto it, the rest resampled to the
horizon's poses at equal arclength (headings along the path, the last pose's kept), then
re-anchored on the robot. Paths are (N, 3) arrays of (x, y, phi); these work in any frame.
"""

import numpy as np

from diffnav.se2 import wrap_angle


def reanchor(paths: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Move each path's first pose to its start, fading the shift out linearly to none at the goal.

    # paths (..., N, 3), starts (..., 3) -> (..., N, 3)
    """
    shift = np.asarray(starts, dtype=np.float64) - paths[..., 0, :]  # (..., 3)
    shift[..., 2] = wrap_angle(shift[..., 2])
    fade = np.linspace(1.0, 0.0, paths.shape[-2])[:, None]  # (N, 1)
    warm = paths + fade * shift[..., None, :]
    warm[..., 2] = wrap_angle(warm[..., 2])
    return warm


def arclength(path: np.ndarray) -> np.ndarray:
    """Cumulative xy length at each pose, 0 at the first.  # (N, 3) -> (N,)"""
    steps = np.hypot(*np.diff(path[:, :2], axis=0).T)  # (N - 1,)
    return np.concatenate([[0.0], np.cumsum(steps)])


def project(path: np.ndarray, point: np.ndarray) -> float:
    """Arclength of the point of the polyline nearest to `point` (x, y).  # (N, 3), (2,) -> float"""
    a, b = path[:-1, :2], path[1:, :2]  # (N - 1, 2)
    seg = b - a
    length2 = (seg**2).sum(axis=1)
    t = np.clip(((point[:2] - a) * seg).sum(axis=1) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    nearest = a + t[:, None] * seg
    k = int(np.argmin(((nearest - point[:2]) ** 2).sum(axis=1)))
    return float(arclength(path)[k] + t[k] * np.sqrt(length2[k]))


def resample(path: np.ndarray, s_from: float, count: int) -> np.ndarray:
    """`count` poses at equal arclength from s_from to the path's end.  # (N, 3) -> (count, 3)

    Positions are interpolated along the polyline; each heading points along the path
    (the direction of its segment), except the last pose's, which is the path's own (the
    goal heading). A path with no length left is its last pose repeated.
    """
    s = arclength(path)
    total = s[-1]
    s_from = float(np.clip(s_from, 0.0, total))
    targets = np.linspace(s_from, total, count)  # (count,)
    x, y = np.interp(targets, s, path[:, 0]), np.interp(targets, s, path[:, 1])
    if total - s_from <= 0.0:
        return np.repeat(path[-1:], count, axis=0).astype(np.float64)
    seg = np.clip(np.searchsorted(s, targets, side="right") - 1, 0, len(path) - 2)  # (count,)
    d = path[seg + 1, :2] - path[seg, :2]
    heading = np.arctan2(d[:, 1], d[:, 0])
    heading[-1] = path[-1, 2]
    return np.stack([x, y, wrap_angle(heading)], axis=1)


def remaining(path: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """What is left of `path` for a robot at `pose`: cut at its projection, resampled to N poses.

    # (N, 3), (3,) -> (N, 3). The first pose is the projection (re-anchor it on the robot).
    """
    return resample(path, project(path, pose), len(path))


def straight(start: np.ndarray, goal: np.ndarray, count: int) -> np.ndarray:
    """`count` poses on the segment from start to goal, heading along it, the last the goal's.

    # (3,), (3,) -> (count, 3); with start at the goal, the goal repeated.
    """
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    return resample(np.stack([start, goal]), 0.0, count)
