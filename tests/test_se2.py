"""SE(2) helpers against independent homogeneous-matrix computations."""

import numpy as np

from diffnav.se2 import between, compose, wrap_angle


def _matrix(pose):
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.array([[c, -s, pose[0]], [s, c, pose[1]], [0.0, 0.0, 1.0]])


def _pose(m):
    return np.array([m[0, 2], m[1, 2], np.arctan2(m[1, 0], m[0, 0])])


def test_wrap_angle_range_and_seam():
    phi = np.linspace(-20.0, 20.0, 4001)
    w = wrap_angle(phi)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(phi), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(phi), atol=1e-12)
    assert wrap_angle(np.pi) == np.pi and wrap_angle(-np.pi) == np.pi
    above_pi = np.nextafter(np.pi, 4.0)
    assert -np.pi < wrap_angle(above_pi) <= np.pi


def test_compose_and_between_match_matrices():
    rng = np.random.default_rng(0)
    for _ in range(100):
        a = rng.uniform([-2, -2, -np.pi], [2, 2, np.pi])
        d = rng.uniform([-1, -1, -np.pi], [1, 1, np.pi])
        expected = _pose(_matrix(a) @ _matrix(d))
        got = compose(a, d)
        np.testing.assert_allclose(got[:2], expected[:2], atol=1e-12)
        assert abs(wrap_angle(got[2] - expected[2])) < 1e-12
        np.testing.assert_allclose(between(a, got)[:2], d[:2], atol=1e-12)
        assert abs(wrap_angle(between(a, got)[2] - d[2])) < 1e-12
