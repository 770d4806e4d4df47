"""Path geometry for replanning: re-anchoring, progress along a path, arclength resampling.

A robot that replans drives part of its last path between calls. The warm start keeps what
is left: the path is cut at the robot's projection onto it, the rest resampled to the
horizon's poses at equal arclength (headings interpolated as the path has them), then
re-anchored on the robot. Paths are (N, 3) arrays of (x, y, phi); these work in any frame.
"""

from functools import lru_cache

import numpy as np

from diffnav.se2 import wrap_angle


@lru_cache(maxsize=16)
def _ramp(count: int) -> np.ndarray:
    """0 -> 1 in `count` equal steps, shared read-only: a replan re-anchors and resamples twice
    each, and np.linspace is a dozen numpy calls.  # (count,)"""
    ramp = np.linspace(0.0, 1.0, count)
    ramp.flags.writeable = False
    return ramp


def reanchor(paths: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Move each path's first pose to its start, fading the shift out linearly to none at the goal.

    # paths (..., N, 3), starts (..., 3) -> (..., N, 3)
    """
    shift = np.asarray(starts, dtype=np.float64) - paths[..., 0, :]  # (..., 3)
    shift[..., 2] = wrap_angle(shift[..., 2])
    fade = 1.0 - _ramp(paths.shape[-2])[:, None]  # (N, 1) 1 -> 0; a lone pose (N = 1) moves all the way
    warm = paths + fade * shift[..., None, :]
    warm[..., 2] = wrap_angle(warm[..., 2])
    return warm


def arclength(path: np.ndarray) -> np.ndarray:
    """Cumulative xy length at each pose, 0 at the first.  # (N, 3) -> (N,)"""
    step = path[1:, :2] - path[:-1, :2]  # (N - 1, 2)
    s = np.zeros(len(path))
    np.hypot(step[:, 0], step[:, 1]).cumsum(out=s[1:])
    return s


def project(path: np.ndarray, point: np.ndarray, s: np.ndarray | None = None) -> float:
    """Arclength of the point of the polyline nearest to `point` (x, y); `s` = arclength(path)
    when the caller has it.  # (N, 3), (2,) -> float"""
    a = path[:-1, :2]  # (N - 1, 2)
    seg = path[1:, :2] - a
    length2 = (seg * seg).sum(axis=1)
    t = (((point[:2] - a) * seg).sum(axis=1) / np.where(length2 > 0, length2, 1.0)).clip(0.0, 1.0)
    miss = a + t[:, None] * seg - point[:2]  # (N - 1, 2) from the point to each segment's nearest
    k = int((miss * miss).sum(axis=1).argmin())
    s = arclength(path) if s is None else s
    return float(s[k] + t[k] * np.sqrt(length2[k]))


def resample(path: np.ndarray, s_from: float, count: int, s: np.ndarray | None = None) -> np.ndarray:
    """`count` poses at equal arclength from s_from to the path's end; `s` = arclength(path)
    when the caller has it.  # (N, 3) -> (count, 3)

    Positions and headings (unwrapped, the short way between poses) are interpolated in
    arclength: the models' paths turn their heading gradually from the robot's to the goal's
    (diffnav.sim.expert), not along the tangent, and a warm start must look like one. A path
    with no length left is its last pose repeated.
    """
    s = arclength(path) if s is None else s
    if s[-1] <= 0.0:
        return np.repeat(path[-1:], count, axis=0).astype(np.float64)
    lo = min(max(float(s_from), 0.0), s[-1])
    targets = lo + _ramp(count) * (s[-1] - lo)  # (count,) equal steps to the end
    phi = np.zeros(len(path))  # unwrapped headings
    wrap_angle(path[1:, 2] - path[:-1, 2]).cumsum(out=phi[1:])
    phi += path[0, 2]
    out = np.empty((count, 3))
    out[:, 0] = np.interp(targets, s, path[:, 0])
    out[:, 1] = np.interp(targets, s, path[:, 1])
    out[:, 2] = wrap_angle(np.interp(targets, s, phi))
    return out


def remaining(path: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """What is left of `path` for a robot at `pose`: cut at its projection, resampled to N poses.

    # (N, 3), (3,) -> (N, 3). The first pose is the projection (re-anchor it on the robot).
    """
    s = arclength(path)
    return resample(path, project(path, pose, s), len(path), s)


def straight(start: np.ndarray, goal: np.ndarray, count: int) -> np.ndarray:
    """`count` poses on the segment from start to goal, the heading turning linearly (the short
    way) from the start's to the goal's, as the models' paths do.  # (3,), (3,) -> (count, 3)"""
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    t = _ramp(count)[:, None]  # (count, 1)
    line = start + t * np.array([*(goal[:2] - start[:2]), wrap_angle(goal[2] - start[2])])
    line[:, 2] = wrap_angle(line[:, 2])
    return line
