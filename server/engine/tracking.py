"""A session's estimate between replans: the odometry in the model's frame, the motion priors, and
the discrete Bayes filter over its pose hypotheses.

Why apart from diffnav_server.engine.replanning: these are the pure pieces (no engine, no
graphs), each small enough to test against an independent computation; the replanner calls them.
"""

import numpy as np
from diffnav_server.engine.errors import InvalidError

from diffnav.constants import CELL
from diffnav.diffusion.posterior import SCAN_TEMPERATURE, Modes
from diffnav.se2 import compose, wrap_angle

MOTION_SIGMA_XY = 0.04  # normalized: the motion prior's std in position (2% of the map side) ...
MOTION_SIGMA_FRACTION = 0.2  # ... plus this share of the distance driven since the last replan
MOTION_SIGMA_THETA = 0.15  # radians, the motion prior's heading std
NEAR_SIGMAS = 3.0  # a sample is near the prediction within this many motion stds (position)
# The odometry prediction's std when a tracked start is matched to the scan (normalized / rad):
# a floor, plus this share of the motion. Warm starts drift a pixel at a time where the scan
# constrains a direction weakly (open ground beside the robot), no step costing more than
# track_cost (held-out circles: 7 pixels in 60 replans, then a false arrival); the prior holds
# them there, the scan wins where it sees.
TRACK_SIGMA_XY = 0.5 * CELL
TRACK_SIGMA_THETA = 0.03
TRACK_SIGMA_FRACTION = 0.1
MIN_HYPOTHESIS = 0.01  # a session drops pose hypotheses lighter than this


def odometry_motion(odo: np.ndarray | None, frame) -> np.ndarray:
    """Odometry (dx, dy, dtheta) in meters -> the normalized frame; None = no motion.  # (3,)

    A translation longer than the map's diagonal is no robot's motion between two replans (422).
    """
    if odo is None:
        return np.zeros(3)
    if odo.shape != (3,):
        raise InvalidError("odometry must be (dx, dy, dtheta)")
    motion = np.array([*frame.range_to_norm(odo[:2]), wrap_angle(odo[2])])
    if np.hypot(motion[0], motion[1]) > 2.0 * np.sqrt(2.0):
        raise InvalidError("odometry moves the robot farther than the map's diagonal since the last replan")
    return motion


def motion_sigma(driven: float) -> float:
    """The motion prior's position std after driving `driven` (normalized units)."""
    return MOTION_SIGMA_XY + MOTION_SIGMA_FRACTION * driven


def track_prior(predicted: np.ndarray, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The odometry prediction as a Gaussian prior for ScanModel.track: (mean (3,), inv_sigma (3,))."""
    driven = float(np.hypot(motion[0], motion[1]))
    sigma_xy = TRACK_SIGMA_XY + TRACK_SIGMA_FRACTION * driven
    sigma_theta = TRACK_SIGMA_THETA + TRACK_SIGMA_FRACTION * abs(float(motion[2]))
    return predicted, 1.0 / np.array([sigma_xy, sigma_xy, sigma_theta])


def motion_log_prior(starts: np.ndarray, predicted: np.ndarray, driven: float) -> np.ndarray:
    """Log density (up to a constant) of each start under the motion prior.  # (S, 3) -> (S,)"""
    sigma_xy = motion_sigma(driven)
    d_xy = ((starts[:, :2] - predicted[:2]) ** 2).sum(axis=1) / sigma_xy**2
    d_theta = (wrap_angle(starts[:, 2] - predicted[2]) / MOTION_SIGMA_THETA) ** 2
    return -0.5 * (d_xy + d_theta)


def fits_near(costs, usable, starts, predicted, driven, track_cost) -> bool:
    """Whether some usable sample near the prediction fits the scan (cost <= track_cost).

    # (S,), (S,), (S, 3), (3,) -> bool. Then the motion prior weighs in; else the global mode.
    """
    near = np.hypot(*(starts[:, :2] - predicted[:2]).T) <= NEAR_SIGMAS * motion_sigma(driven)
    return bool((usable & near & (costs <= track_cost)).any())


def reweighed(
    modes: Modes,
    motion: np.ndarray,
    start: np.ndarray,
    scan_model,
    points,
    temperature: float = SCAN_TEMPERATURE,
) -> tuple[Modes, bool]:
    """The session's pose hypotheses after one more scan; and whether an alternative now leads.

    A discrete Bayes filter over the last answer's modes: each is moved by the odometry (the
    first onto the tracked start), judged at its peak on the likelihood field (all at once), and
    weighed by its last weight times the likelihood there, exp(-cost / temperature); those
    lighter than MIN_HYPOTHESIS are dropped. Sorted by weight, the tracked start first on ties:
    when another hypothesis leads, the scans since the opening fit it better and the caller
    moves the session onto it. One hypothesis left (the usual case a few replans after an
    unambiguous opening) costs nothing.
    # Modes (K), (3,), (3,) -> Modes (K' <= K), bool
    """
    alive = modes.weights >= MIN_HYPOTHESIS
    alive[0] = True  # the tracked start, whatever its last weight
    poses = compose(modes.poses[alive], motion)  # (K, 3)
    poses[0] = start
    spreads, prior = modes.spreads[alive], np.maximum(modes.weights[alive], MIN_HYPOTHESIS)  # (K, 3), (K,)
    none = np.zeros(0, dtype=np.int64)  # no samples behind carried hypotheses
    if len(poses) == 1:
        return Modes(poses, np.ones(1), spreads, none), False
    peaks, costs = scan_model.refine_many(poses, points)  # (K, 3), (K,)
    peaks[0] = start  # the tracked start stays the session's estimate
    logw = np.log(prior) - (costs - costs.min()) / temperature
    weights = np.exp(logw - logw.max())
    weights /= weights.sum()
    order = np.argsort(-weights, kind="stable")
    order = order[weights[order] >= MIN_HYPOTHESIS]  # the leader always passes: it weighs >= 1 / K
    kept = weights[order]
    return Modes(peaks[order], kept / kept.sum(), spreads[order], none), bool(order[0] != 0)
