"""Local refinement of a pose on a likelihood field: a few robust least-squares steps.

The diffusion model's samples sit on its own resolution (a sample is right to about a pixel);
the scan's endpoints say more. Refinement moves one pose so that its ray endpoints land on
obstacle edges: residual k is the signed distance at endpoint k over `scale` (the distance
that counts as one missed ray), with a soft-L1 loss so that rays hitting things the map
lacks (or a wrong endpoint) cannot drag the pose. scipy's trust-region least squares does
the steps; the Jacobian is the field's gradient (central differences of the bilinear field)
through the endpoint geometry.

The field is anything `field(points (..., 2)) -> (...)` signed distance: the model raster's
(diffnav.scan_model.LikelihoodField) or a map's own, at its resolution.
"""

from collections.abc import Callable

import numpy as np
from scipy.optimize import least_squares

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
