"""Choosing one answer from many samples, as in the paper: reject the samples that collide
with the raster (and those with a jump between poses, which no robot can follow), then
take the one whose start pose has the highest Gaussian KDE density ("kde"); or, instead
of the densest, the one whose start pose the LIDAR scan fits best under the measurement
model of diffnav.scan_model ("scan"). KDE trusts the sample cloud's shape: when the model
spreads its mass over several poses it can pick a dense wrong one. The scan cost checks
each sample against the sensor: one good sample among 64 suffices.

Bandwidth: fixed, tied to the 2% success tolerance: 0.04 in x and y (2% of the map
width 2.0, about one pixel) and 2% of 2 pi = 0.126 in cos phi and sin phi (the chord of
that heading error). Two samples then support each other when they agree within the
tolerance the answer is judged by. We do not use scipy.stats.gaussian_kde: its kernel
is the samples' covariance times a factor (Scott's rule), which is singular when the
samples coincide or are fewer than the 4 dimensions, and spans the gap between modes
when the samples are multi-modal, blurring exactly the decision KDE is there to make.
"""

import numpy as np
from scipy.spatial.distance import cdist

from diffnav.maps import raster_occupied
from diffnav.metrics import has_jump, localization_ok, path_length

AGREE_TOL = 0.01  # starts this close (half the finest success tolerance) are the same start
KDE_BANDWIDTH_XY = 0.02 * 2.0  # 2% of the map width
KDE_BANDWIDTH_HEADING = 0.02 * 2.0 * np.pi  # 2% of the full turn, in units of (cos phi, sin phi)


def _clip_to_map(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Liang-Barsky: the parameter range [t_enter, t_exit] of each segment inside [-1, 1]^2.

    # (..., 2), (..., 2) -> 2 x (...); t_enter > t_exit where a segment misses the map.
    """
    d = p1 - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        t_a, t_b = (-1.0 - p0) / d, (1.0 - p0) / d
    inside = np.abs(p0) <= 1.0  # axis-parallel segments: all or nothing on that axis
    t_lo = np.where(d != 0.0, np.minimum(t_a, t_b), np.where(inside, -np.inf, np.inf))
    t_hi = np.where(d != 0.0, np.maximum(t_a, t_b), np.where(inside, np.inf, -np.inf))
    return np.maximum(t_lo.max(axis=-1), 0.0), np.minimum(t_hi.min(axis=-1), 1.0)


def path_collides_raster(paths: np.ndarray, occ: np.ndarray) -> np.ndarray:
    """Whether each path touches an occupied cell.  # (S, N, 3), (H, W) -> (S,) bool

    Checks every pose and points on the straight segments between consecutive poses at
    most half a cell apart (each segment split by its own length); space outside [-1, 1]^2
    is free. Paths with non-finite poses count as colliding (they are unusable). Called per
    replan on one path (and on the metric map, up to 4096^2): a bool raster is used as it is,
    and segments are clipped to the map only when some pose lies outside it.
    """
    paths = np.asarray(paths, dtype=np.float64)
    occ = np.asarray(occ)
    if paths.ndim != 3 or paths.shape[-1] != 3 or paths.shape[1] < 1:
        raise ValueError(f"paths must have shape (S, N, 3) with N >= 1, got {paths.shape}")
    if occ.ndim != 2:
        raise ValueError(f"occupancy must have shape (H, W), got {occ.shape}")
    if len(paths) == 0:
        return np.zeros(0, bool)
    occ = occ if occ.dtype == bool else occ > 0.5
    height, width = occ.shape
    finite = np.isfinite(paths).all(axis=(1, 2))  # (S,)
    xy = paths[..., :2] if finite.all() else np.where(finite[:, None, None], paths[..., :2], 0.0)  # (S, N, 2)
    p0, p1 = (xy[:, :-1], xy[:, 1:]) if xy.shape[1] > 1 else (xy, xy)  # (S, M, 2) each
    span = p1 - p0  # (S, M, 2) the part of each segment inside the map, from `start`
    start, hits_map = p0, None
    if np.abs(xy).max(initial=0.0) > 1.0:  # the map is convex: with every pose inside, so is every segment
        t_enter, t_exit = _clip_to_map(p0, p1)  # (S, M)
        hits_map = t_enter <= t_exit
        t_enter, t_exit = np.where(hits_map, t_enter, 0.0), np.where(hits_map, t_exit, 0.0)  # no inf - inf
        start = p0 + t_enter[..., None] * span
        span = (t_exit - t_enter)[..., None] * span
    half_cell = 0.5 * 2.0 / max(height, width)
    counts = np.maximum(np.ceil(np.sqrt((span**2).sum(axis=-1)) / half_cell), 1).astype(np.int64)  # (S, M)
    if counts.size * (counts.max() + 1) <= 2 * (counts + 1).sum():  # similar lengths: a dense grid
        k = np.arange(counts.max() + 1)  # (K,) a segment's points past its own count repeat its end
        frac = np.minimum(k / counts[..., None], 1.0)  # (S, M, K)
        points = start[..., None, :] + frac[..., None] * span[..., None, :]  # (S, M, K, 2)
        segment_hit = raster_occupied(occ, points).any(axis=-1)  # (S, M)
    else:  # one long segment among short ones: each segment's own points, ragged
        flat = counts.ravel()
        seg = np.repeat(np.arange(flat.size), flat + 1)  # (P,) each segment's count + 1 points
        first = np.cumsum(flat + 1) - (flat + 1)  # (S * M,) where each segment's points begin
        frac = (np.arange(seg.size) - first[seg]) / flat[seg]  # (P,) 0, 1 / count, ..., 1: as above
        points = start.reshape(-1, 2)[seg] + frac[:, None] * span.reshape(-1, 2)[seg]  # (P, 2)
        segment_hit = np.logical_or.reduceat(raster_occupied(occ, points), first).reshape(counts.shape)
    if hits_map is not None:
        segment_hit &= hits_map  # a segment that misses the map sampled a stand-in point
    return segment_hit.any(axis=1) | ~finite


def usable_paths(paths: np.ndarray, occ: np.ndarray) -> np.ndarray:
    """The samples selection may choose: collision-free on the raster and without a jump
    between consecutive poses (diffnav.metrics.has_jump, the rule success is judged by).

    # (S, N, 3), (H, W) -> (S,) bool. A jump is mostly where the start pose (denoised by the
    joint model's localizer branch) and the rest of the path settled on different poses.
    """
    usable = ~has_jump(paths)  # only those need the (costlier) collision check
    usable[usable] = ~path_collides_raster(paths[usable], occ)
    return usable


def kde_select(start_poses: np.ndarray, valid: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """Index of the densest valid start pose and the KDE density at every sample.  # (S, 3) -> int, (S,)

    Kernels sit on the valid samples (all finite samples when none is valid); the density
    is that of a Gaussian KDE over (x, y, cos phi, sin phi) with the fixed bandwidth above,
    evaluated at every sample. Ties go to the lowest index.
    """
    poses = np.asarray(start_poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) == 0:
        raise ValueError(f"start poses must have shape (S, 3) with S >= 1, got {poses.shape}")
    valid = np.ones(len(poses), bool) if valid is None else np.asarray(valid, dtype=bool)
    if valid.shape != (len(poses),):
        raise ValueError(f"valid must have shape ({len(poses)},), got {valid.shape}")
    finite = np.isfinite(poses).all(axis=1)
    if not finite.any():
        raise ValueError("no sample has a finite start pose")
    centers = valid & finite if (valid & finite).any() else finite  # (S,)
    safe = np.where(finite[:, None], poses, 0.0)
    h = np.array([KDE_BANDWIDTH_XY] * 2 + [KDE_BANDWIDTH_HEADING] * 2)
    features = np.stack([safe[:, 0], safe[:, 1], np.cos(safe[:, 2]), np.sin(safe[:, 2])], axis=1)  # (S, 4)
    features = features / h
    sq_dist = cdist(features, features[centers], "sqeuclidean")  # (S, C)
    log_norm = np.log(centers.sum()) + 2.0 * np.log(2.0 * np.pi) + np.log(h).sum()
    log_kernels = -0.5 * sq_dist
    peak = log_kernels.max(axis=1)  # (S,) log-sum-exp by hand: scipy's takes 2.5x as long at 512 x 512
    density = np.exp(np.log(np.exp(log_kernels - peak[:, None]).sum(axis=1)) + peak - log_norm)
    density[~finite] = 0.0
    index = int(np.argmax(np.where(centers, density, -1.0)))
    return index, density


def shortest_agreeing(paths: np.ndarray, valid: np.ndarray, index: int) -> int:
    """Among the valid paths whose start agrees with path `index`'s within AGREE_TOL, the shortest.

    # (S, N, 3), (S,) -> int. The rules choose where the robot is; every valid sample that
    starts there is a feasible plan from that pose, so the planner returns the shortest
    (on 32 held-out circle scenes it cut the length over the expert's from +12% to +4%, at
    equal success).
    Returns `index` itself for single poses (the localizer) and when it is not valid.
    """
    paths = np.asarray(paths, dtype=np.float64)
    if paths.shape[1] == 1:
        return int(index)
    agree = np.asarray(valid, dtype=bool) & localization_ok(paths[:, 0], paths[index, 0], AGREE_TOL)
    if not agree[index]:
        return int(index)
    candidates = np.flatnonzero(agree)
    return int(candidates[np.argmin(path_length(paths[candidates]))])


def scan_select(costs: np.ndarray, valid: np.ndarray | None = None) -> int:
    """Index of the valid sample with the lowest scan cost (all samples when none is valid).

    # (S,), (S,) -> int; ties go to the lowest index. Non-finite costs never win while a
    finite one exists.
    """
    costs = np.asarray(costs, dtype=np.float64)
    if costs.ndim != 1 or len(costs) == 0:
        raise ValueError(f"costs must have shape (S,) with S >= 1, got {costs.shape}")
    valid = np.ones(len(costs), bool) if valid is None else np.asarray(valid, dtype=bool)
    if valid.shape != costs.shape:
        raise ValueError(f"valid must have shape {costs.shape}, got {valid.shape}")
    finite = np.isfinite(costs)
    if not finite.any():
        raise ValueError("no sample has a finite scan cost")
    pool = valid & finite if (valid & finite).any() else finite
    return int(np.argmin(np.where(pool, costs, np.inf)))
