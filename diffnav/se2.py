"""SE(2) helpers in numpy: angle wrapping and pose composition.

Poses are arrays (..., 3) of (x, y, phi); headings are wrapped to (-pi, pi].
"""

import numpy as np


def wrap_angle(phi: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi] (REP 103 convention of the wire contract)."""
    phi = np.asarray(phi)
    wrapped = np.pi - np.mod(np.pi - phi, 2.0 * np.pi)
    # mod can round up to exactly 2*pi for angles a hair above pi: fold that -pi back to pi.
    return np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)[()]


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """pose * delta: apply a motion `delta` expressed in the frame of `pose`.  # (..., 3)"""
    pose = np.asarray(pose, dtype=np.float64)
    delta = np.asarray(delta, dtype=np.float64)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x = pose[..., 0] + c * delta[..., 0] - s * delta[..., 1]
    y = pose[..., 1] + s * delta[..., 0] + c * delta[..., 1]
    return np.stack([x, y, wrap_angle(pose[..., 2] + delta[..., 2])], axis=-1)


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^-1 * b: the motion from pose a to pose b, in a's frame (inverse of `compose`)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)
