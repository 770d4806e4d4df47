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
    return ((prior_offset(poses, mean) * inv_sigma) ** 2).sum(axis=1)


def prior_offset(poses: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """pose - mean, the heading wrapped.  # (S, 3), (S, 3) or (3,) -> (S, 3)"""
    offset = poses - mean
    offset[:, 2] = wrap_angle(offset[:, 2])
    return offset


def refine_batch(
    field,
    poses: np.ndarray,
    rays: np.ndarray,
    scale: float,
    steps: int = 12,
    prior=None,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """Levenberg-Marquardt on many poses at once: the soft-L1 objective of diffnav.scan_refine,
    sum_k 2 (sqrt(1 + (d_k / scale)^2) - 1), by iteratively reweighted Gauss-Newton steps with
    the field's central-difference gradient; a pose keeps a step only where it lowers its own
    objective (else its damping grows).  # (S, 3), (K,) complex -> (S, 3)

    `rays`: the hits as complex offsets from the robot, range * e^(i angle)
    (diffnav.scan_model.ScanPoints.hit_rays).

    `prior` = (mean (S, 3) or (3,), inv_sigma (S, 3) or (3,)) adds a Gaussian prior, `prior_term`,
    so that the pose is the MAP estimate: where the scan constrains a direction weakly (an open
    side of a room, a corridor's axis), the prior holds it. Each pose may have its own rays
    (rays (S, K), several robots' scans stacked): `mask` (S, K) marks the rays,
    the rest is padding that counts nothing.

    One field call per step: each trial's endpoints are sampled with their four gradient taps,
    so an accepted step's gradient is already there (the last trial needs no taps). A session
    refines its start on every replan, a few poses of a few dozen rays, where each numpy call's
    overhead is the cost: the rays are rotated by one complex multiply, and sqrt(1 + r^2) is
    shared by the objective and the next step's IRLS weights."""
    poses = np.array(poses, np.float64).reshape(-1, 3)
    hits = np.full(len(poses), np.shape(rays)[-1]) if mask is None else mask.sum(axis=-1)  # (S,)
    fixed = hits >= 3  # fewer hits cannot fix a pose: it is returned as it is
    if not fixed.any():
        return poses
    start = poses
    h = scale / 4.0
    damping = np.full(len(poses), 1e-3)
    precision = None if prior is None else np.asarray(prior[1], np.float64) ** 2  # (3,) or (S, 3)
    # The center and its central-difference taps.  # (5, 1, 1, 2)
    taps = np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])[:, None, None, :]
    count = np.shape(rays)[-1]  # padding has r = 0: sqrt(1 + r^2) - 1 = 0 there

    # (S, 3) -> field / scale (T, S, K) at the endpoints (and taps), rays, sqrt(1 + r^2), prior
    # offset, objective
    def evaluate(p, taps):
        z = np.exp(1j * p[:, 2:3]) * rays  # (S, K) each endpoint's offset from the pose, dx + i dy
        pts = (p[:, :2].view(np.complex128) + z)[..., None].view(np.float64)  # (S, K, 2)
        f = field(pts + taps) / scale
        f = f if mask is None else f * mask  # padding: no residual, no gradient
        q = np.sqrt(1.0 + f[0] ** 2)  # (S, K)
        value = 2.0 * (q.sum(axis=1) - count)
        offset = None
        if prior is not None:
            offset = prior_offset(p, prior[0])
            value = value + ((offset * prior[1]) ** 2).sum(axis=1)
        return f, z, q, offset, value

    f, z, q, offset, current = evaluate(poses, taps)
    for step in range(steps):
        jac = np.empty((*z.shape, 3))  # (S, K, 3)
        g = jac[..., :2].transpose(2, 0, 1)  # (2, S, K) views: d field / dx, d field / dy
        np.subtract(f[1::2], f[2::2], out=g)
        g /= 2 * h
        np.subtract(g[1] * z.real, g[0] * z.imag, out=jac[..., 2])
        wj = (jac / q[..., None]).transpose(0, 2, 1)  # (S, 3, K) IRLS weights of soft-L1
        jtj = wj @ jac  # (S, 3, 3)
        jtr = (wj @ f[0][..., None])[..., 0]  # (S, 3)
        diagonal = jtj.reshape(-1, 9)[:, ::4]  # (S, 3) a view of each pose's diagonal
        if prior is not None:  # squared-loss residuals (pose - mean) * inv_sigma, Jacobian diag(inv_sigma)
            diagonal += precision
            jtr = jtr + precision * offset
        diagonal += damping[:, None] * (diagonal + 1e-9)
        trial = poses - np.linalg.solve(jtj, jtr[..., None])[..., 0]  # (S, 3)
        f_t, z_t, q_t, offset_t, value = evaluate(trial, taps if step < steps - 1 else taps[:1])
        better = value < current
        if better.all():
            poses, f, z, q, offset, current = trial, f_t, z_t, q_t, offset_t, value
        elif better.any():
            rows = better[:, None]
            poses, current = np.where(rows, trial, poses), np.where(better, value, current)
            if step < steps - 1:  # the last step's trials have no taps, and nothing follows them
                f, z, q = np.where(rows, f_t, f), np.where(rows, z_t, z), np.where(rows, q_t, q)
                offset = None if prior is None else np.where(rows, offset_t, offset)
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
