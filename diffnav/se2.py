"""SE(2) helpers in numpy: angle wrapping and pose composition.

Poses are arrays (..., 3) of (x, y, phi); headings are wrapped to (-pi, pi].
"""

import numpy as np


def wrap_angle(phi: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi] (REP 103 convention of the wire contract)."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(phi), 2.0 * np.pi)
    # mod can round up to exactly 2*pi for angles a hair above pi: that -pi is pi. (In place:
    # a replan wraps ~20 small arrays, where each numpy call's overhead is the cost.)
    if wrapped.ndim == 0:
        return -wrapped if wrapped <= -np.pi else wrapped
    return np.negative(wrapped, out=wrapped, where=wrapped <= -np.pi)


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """pose * delta: apply a motion `delta` expressed in the frame of `pose`.  # (..., 3)"""
    pose = np.asarray(pose, dtype=np.float64)
    delta = np.asarray(delta, dtype=np.float64)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    out = np.empty(np.broadcast_shapes(pose.shape, delta.shape))  # (..., 3)
    out[..., 0] = pose[..., 0] + c * delta[..., 0] - s * delta[..., 1]
    out[..., 1] = pose[..., 1] + s * delta[..., 0] + c * delta[..., 1]
    out[..., 2] = wrap_angle(pose[..., 2] + delta[..., 2])
    return out


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^-1 * b: the motion from pose a to pose b, in a's frame (inverse of `compose`)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)
