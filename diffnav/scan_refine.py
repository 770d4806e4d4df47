"""Local refinement of a pose on a likelihood field: a few robust least-squares steps.

The diffusion model's samples sit on its own resolution (a sample is right to about a pixel);
the scan's endpoints say more. Refinement moves one pose so that its ray endpoints land on
obstacle edges: residual k is the signed distance at endpoint k over `scale` (the distance
that counts as one missed ray), with a soft-L1 loss so that rays hitting things the map
lacks (or a wrong endpoint) cannot drag the pose. scipy's trust-region least squares does
the steps for one pose (`refine_pose`); the Jacobian is the field's gradient (central
differences of the bilinear field) through the endpoint geometry. `refine_batch` takes the
same objective for many poses at once (one vectorized Levenberg-Marquardt: 24 poses in 26 ms
against 260 ms one by one), for the modes' peaks and a real map's best proposals.

The field is anything `field(points (..., 2)) -> (...)` signed distance: the model raster's
(diffnav.scan_model.LikelihoodField) or a map's own, at its resolution.
"""

from collections.abc import Callable

import numpy as np
from scipy.optimize import least_squares

from diffnav.se2 import wrap_angle

Field = Callable[[np.ndarray], np.ndarray]


def refine_pose(
    field: Field,
    pose: np.ndarray,
    hit_angle: np.ndarray,
    hit_range: np.ndarray,
    scale: float,
    max_steps: int = 8,
    step: float | None = None,
) -> np.ndarray:
    """The pose whose hits fit the field best near `pose`.  # (3,), (K,), (K,) -> (3,)

    `step` is the finite-difference step of the field's gradient (default: scale / 4).
    Fewer than 3 hits cannot fix a pose: it is returned as it is.
    """
    pose = np.asarray(pose, dtype=np.float64)
    hit_angle = np.asarray(hit_angle, dtype=np.float64)
    hit_range = np.asarray(hit_range, dtype=np.float64)
    if len(hit_angle) < 3 or not np.isfinite(pose).all():
        return pose.copy()
    h = scale / 4.0 if step is None else step
    dx, dy = np.array([h, 0.0]), np.array([0.0, h])

    def geometry(p):
        theta = p[2] + hit_angle  # (K,)
        c, s = np.cos(theta), np.sin(theta)
        return np.stack([p[0] + hit_range * c, p[1] + hit_range * s], axis=-1), c, s  # (K, 2)

    def residuals(p):
        points, _, _ = geometry(p)
        return field(points) / scale  # (K,)

    def jacobian(p):
        points, c, s = geometry(p)
        gx = (field(points + dx) - field(points - dx)) / (2 * h)  # (K,)
        gy = (field(points + dy) - field(points - dy)) / (2 * h)
        dtheta = gx * (-hit_range * s) + gy * (hit_range * c)
        return np.stack([gx, gy, dtheta], axis=1) / scale  # (K, 3)

    fit = least_squares(
        residuals, pose, jac=jacobian, loss="soft_l1", f_scale=1.0, max_nfev=max_steps, method="trf"
    )
    return fit.x


def prior_term(poses: np.ndarray, prior) -> np.ndarray:
    """Sum of squared prior residuals, ((pose - mean) * inv_sigma)^2 (heading wrapped); 0 without
    a prior.  # (S, 3), (mean (S, 3) or (3,), inv_sigma (3,)) | None -> (S,)"""
    if prior is None:
        return np.zeros(len(poses))
    mean, inv_sigma = prior
    offset = poses - mean
    offset[:, 2] = wrap_angle(offset[:, 2])
    return ((offset * inv_sigma) ** 2).sum(axis=1)


def refine_batch(
    field,
    poses: np.ndarray,
    hit_angle: np.ndarray,
    hit_range: np.ndarray,
    scale: float,
    steps: int = 12,
    prior=None,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """Levenberg-Marquardt on many poses at once: the soft-L1 objective of diffnav.scan_refine,
    sum_k 2 (sqrt(1 + (d_k / scale)^2) - 1), by iteratively reweighted Gauss-Newton steps with
    the field's central-difference gradient; a pose keeps a step only where it lowers its own
    objective (else its damping grows).  # (S, 3), (K,), (K,) -> (S, 3)

    `prior` = (mean (S, 3) or (3,), inv_sigma (S, 3) or (3,)) adds a Gaussian prior, `prior_term`,
    so that the pose is the MAP estimate: where the scan constrains a direction weakly (an open
    side of a room, a corridor's axis), the prior holds it. Each pose may have its own rays
    (hit_angle, hit_range (S, K), several robots' scans stacked): `mask` (S, K) marks the rays,
    the rest is padding that counts nothing.

    One field call per step: each trial's endpoints are sampled with their four gradient taps,
    so an accepted step's gradient is already there (a step runs in ~0.1 ms, per-call overhead
    is most of it, and sessions refine their start on every replan)."""
    poses = np.array(poses, np.float64).reshape(-1, 3)
    hits = np.full(len(poses), np.shape(hit_angle)[-1]) if mask is None else mask.sum(axis=-1)  # (S,)
    fixed = hits >= 3  # fewer hits cannot fix a pose: it is returned as it is
    if not fixed.any():
        return poses
    start = poses
    h = scale / 4.0
    damping = np.full(len(poses), 1e-3)
    precision = np.zeros(3) if prior is None else np.asarray(prior[1], np.float64) ** 2  # (3,) or (S, 3)
    # The center and its central-difference taps, one field call.  # (5, 1, 1, 2)
    taps = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])[:, None, None, :]

    def sampled(p):  # (S, 3) -> (5, S, K) field / scale at the endpoints and taps, (S, K) cos, sin
        theta = p[:, 2:3] + hit_angle
        c, s = np.cos(theta), np.sin(theta)
        pts = np.stack([p[:, :1] + hit_range * c, p[:, 1:2] + hit_range * s], axis=-1)  # (S, K, 2)
        values = field(pts + taps) / scale
        return (values if mask is None else values * mask), c, s  # padding: no residual, no gradient

    def objective(r, p):
        return (2.0 * (np.sqrt(1.0 + r**2) - 1.0)).sum(axis=1) + prior_term(p, prior)  # (S,)

    f, c, s = sampled(poses)
    current = objective(f[0], poses)
    eye = np.eye(3)
    for _ in range(steps):
        r = f[0]  # (S, K)
        gx = (f[1] - f[2]) / (2 * h)  # (S, K)
        gy = (f[3] - f[4]) / (2 * h)
        jac = np.stack([gx, gy, hit_range * (gy * c - gx * s)], axis=-1)  # (S, K, 3)
        wj = jac / np.sqrt(1.0 + r**2)[..., None]  # IRLS weights of soft-L1
        jtj = np.matmul(wj.transpose(0, 2, 1), jac)  # (S, 3, 3)
        jtr = np.matmul(wj.transpose(0, 2, 1), r[..., None])[..., 0]  # (S, 3)
        if prior is not None:  # squared-loss residuals (pose - mean) * inv_sigma, Jacobian diag(inv_sigma)
            offset = poses - prior[0]
            offset[:, 2] = wrap_angle(offset[:, 2])
            jtj = jtj + precision[..., None] * eye  # diag(precision), per pose when (S, 3)
            jtr = jtr + precision * offset
        jtj = jtj + (damping[:, None] * (np.diagonal(jtj, axis1=1, axis2=2) + 1e-9))[:, :, None] * eye
        trial = poses - np.linalg.solve(jtj, jtr[..., None])[..., 0]  # (S, 3)
        f_t, c_t, s_t = sampled(trial)
        value = objective(f_t[0], trial)
        better = value < current
        if better.all():
            poses, f, c, s, current = trial, f_t, c_t, s_t, value
        elif better.any():
            poses = np.where(better[:, None], trial, poses)
            f = np.where(better[:, None], f_t, f)
            c, s = np.where(better[:, None], c_t, c), np.where(better[:, None], s_t, s)
            current = np.where(better, value, current)
        damping = np.where(better, damping / 3.0, damping * 4.0)
    return poses if fixed.all() else np.where(fixed[:, None], poses, start)


def kept_where_better(
    cost, poses: np.ndarray, refined: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """Each refined pose kept only where it lowers its whole cost (`cost(poses) -> (S,)`, free
    space included, which the refinement's objective lacks) and moved at most `reach`; else the
    pose as it was. -> the poses and their costs.  # (S, 3), (S, 3) -> (S, 3), (S,)"""
    refined = np.array(refined, dtype=np.float64)
    refined[:, 2] = wrap_angle(refined[:, 2])
    before, after = np.split(cost(np.concatenate([poses, refined])), 2)  # one call: its fixed cost once
    better = (after < before) & (np.hypot(*(refined[:, :2] - poses[:, :2]).T) <= reach)
    return np.where(better[:, None], refined, poses), np.where(better, after, before)
