"""Wrapped normal on SO(2) against brute-force series, quadrature and numerical derivatives."""

from itertools import pairwise

import numpy as np
import pytest
from scipy import integrate, stats

from diffnav.diffusion import wrapped_normal as wn
from diffnav.se2 import wrap_angle

PHIS = np.linspace(-np.pi + 1e-3, np.pi, 97)


def brute_force_density(phi, mu, sigma, wraps=60):
    k = np.arange(-wraps, wraps + 1)
    return stats.norm.pdf(np.asarray(phi)[..., None] - mu + 2 * np.pi * k, scale=sigma).sum(axis=-1)


@pytest.mark.parametrize("sigma", [0.05, 0.4, 1.0, 3.0, 8.0])
@pytest.mark.parametrize("mu", [0.0, 3.0, -3.1])
def test_log_prob_matches_brute_force_series(sigma, mu):
    expected = brute_force_density(PHIS, mu, sigma)
    mask = expected > 1e-300
    np.testing.assert_allclose(np.exp(wn.log_prob(PHIS, mu, sigma))[mask], expected[mask], rtol=1e-10)


@pytest.mark.parametrize("sigma", [0.2, 1.0, 4.0])
def test_density_integrates_to_one(sigma):
    total, _ = integrate.quad(lambda p: np.exp(wn.log_prob(p, 2.5, sigma)), -np.pi, np.pi, points=[2.5])
    assert total == pytest.approx(1.0, abs=1e-8)


def test_sigma_max_prior_is_near_uniform():
    density = np.exp(wn.log_prob(PHIS, 1.0, 4.0))
    np.testing.assert_allclose(density * 2 * np.pi, 1.0, atol=1e-3)


@pytest.mark.parametrize("sigma", [0.03, 0.3, 1.0, 2.5, 6.0])
@pytest.mark.parametrize("mu", [0.2, 3.0, -3.0])
def test_series_score_matches_numerical_derivative(sigma, mu):
    phis = PHIS[np.abs(wrap_angle(PHIS - mu)) < np.pi - 0.01]  # central differences need no seam
    eps = 1e-5 * min(sigma, 1.0)
    numeric = (wn.log_prob(phis + eps, mu, sigma) - wn.log_prob(phis - eps, mu, sigma)) / (2 * eps)
    np.testing.assert_allclose(wn.score_series(phis, mu, sigma), numeric, rtol=1e-5, atol=1e-6 / sigma**2)


@pytest.mark.parametrize("sigma", [0.002, 0.05, 0.2, wn.EUCLIDEAN_SIGMA])
def test_euclidean_approximation_agrees_where_the_mass_is(sigma):
    mu = 3.0  # next to the seam: phi on both sides of +-pi
    phis = wrap_angle(mu + np.linspace(-5 * sigma, 5 * sigma, 201))
    gap = sigma * np.abs(wn.score_series(phis, mu, sigma) - wn.score_euclidean(phis, mu, sigma))
    assert gap.max() < 1.5e-6


def test_euclidean_approximation_fails_at_large_sigma():
    phis = wrap_angle(1.0 + np.linspace(-2.0, 2.0, 41))
    gap = 1.5 * np.abs(wn.score_series(phis, 1.0, 1.5) - wn.score_euclidean(phis, 1.0, 1.5))
    assert gap.max() > 0.1


def test_score_switches_at_threshold_and_is_stable():
    phi, mu = np.array([0.3, -3.1, 3.1]), np.array([0.1, 3.1, -3.1])
    small, large = 0.01, 1.2
    np.testing.assert_array_equal(wn.score(phi, mu, small), wn.score_euclidean(phi, mu, small))
    np.testing.assert_array_equal(wn.score(phi, mu, large), wn.score_series(phi, mu, large))
    # Tiny sigma, far from the mean (even opposite on the circle): finite everywhere.
    for s in (1e-4, 1e-3):
        assert np.all(np.isfinite(wn.score_series(np.array([np.pi, 0.0]), np.array([0.0, 3.0]), s)))
        assert np.all(np.isfinite(wn.log_prob(np.array([np.pi, 0.0]), np.array([0.0, 3.0]), s)))
    # Crossing the seam the score points the short way: from 3.1 towards -3.1 is +.
    assert wn.score(3.1, -3.1, 0.05) > 0 and wn.score_series(3.1, -3.1, 0.6) > 0


@pytest.mark.parametrize("sigma", [0.3, 1.5, 4.0])
def test_samples_follow_the_wrapped_normal(sigma):
    rng = np.random.default_rng(1)
    mu = 3.0
    phi = wn.sample_wrapped_normal(np.full(100_000, mu), sigma, rng)
    assert phi.min() > -np.pi and phi.max() <= np.pi
    # First circular moment of the wrapped normal: E[exp(i (phi - mu))] = exp(-sigma^2 / 2).
    moment = np.mean(np.exp(1j * (phi - mu)))
    assert moment.real == pytest.approx(np.exp(-(sigma**2) / 2), abs=0.01)
    assert abs(moment.imag) < 0.01
    counts, edges = np.histogram(phi, bins=24, range=(-np.pi, np.pi))
    expected = [
        integrate.quad(lambda p: np.exp(wn.log_prob(p, mu, sigma)), a, b)[0] for a, b in pairwise(edges)
    ]
    np.testing.assert_allclose(counts / len(phi), expected, atol=0.004)


@pytest.mark.parametrize("sigma", [0.1, 0.8, 2.0])
def test_denoising_target_averages_to_tweedie(sigma):
    """E[target | phi] = phi + sigma^2 d/dphi log p_sigma(phi) for a wrapped normal prior on phi0."""
    mu, std = 2.8, 0.3

    def joint(phi0, phi):
        return np.exp(wn.log_prob(phi0, mu, std) + wn.log_prob(phi, phi0, sigma))

    for phi in (-2.9, 0.0, 2.5):
        kw = {"points": [mu, phi], "limit": 200}
        marginal = integrate.quad(lambda p0, phi=phi: joint(p0, phi), -np.pi, np.pi, **kw)[0]
        mean_target = integrate.quad(
            lambda p0, phi=phi: joint(p0, phi) * wn.denoising_target(phi, p0, sigma), -np.pi, np.pi, **kw
        )[0]
        eps = 1e-5
        log_marg = [
            np.log(integrate.quad(lambda p0, q=q: joint(p0, q), -np.pi, np.pi, **kw)[0])
            for q in (phi - eps, phi + eps)
        ]
        tweedie = phi + sigma**2 * (log_marg[1] - log_marg[0]) / (2 * eps)
        assert mean_target / marginal == pytest.approx(tweedie, abs=1e-5)


def test_denoising_target_offsets_stay_within_pi():
    phi, phi0 = np.meshgrid(np.linspace(-np.pi, np.pi, 61), np.linspace(-np.pi, np.pi, 61))
    for sigma in (0.01, 0.5, 1.5, 4.0):
        offset = wn.denoising_target(phi, phi0, sigma) - phi
        assert np.abs(offset).max() <= np.pi + 1e-12
    small = wn.denoising_target(3.1, -3.1, 0.01)  # clean heading across the seam, unwrapped
    assert small == pytest.approx(-3.1 + 2 * np.pi, abs=1e-9)


def brute_force_score(phi, mu, sigma, wraps=wn.NUM_WRAPS):
    """The series' score with every term k in [-wraps, wraps], straight from the definition."""
    shifted = wrap_angle(np.asarray(phi) - mu)[..., None] + 2 * np.pi * np.arange(-wraps, wraps + 1)
    weights = np.exp(-0.5 * (shifted / sigma) ** 2)
    return -(weights * shifted).sum(-1) / (weights.sum(-1) * sigma**2)


@pytest.mark.parametrize("sigma", [0.5, 1.0, 1.7, 2.0, 2.83, 4.0, 7.0, 12.0])
@pytest.mark.parametrize("mu", [0.0, 3.1, -2.0])
def test_series_score_with_fewer_wraps_equals_the_full_truncation(sigma, mu):
    assert 1 <= wn.wraps_needed(sigma) <= wn.NUM_WRAPS
    np.testing.assert_allclose(
        wn.score_series(PHIS, mu, sigma), brute_force_score(PHIS, mu, sigma), rtol=1e-12, atol=1e-14
    )
    # The bound is not loose by more than one term: one wrap fewer would already differ.
    fewer = wn.wraps_needed(sigma) - 1
    if fewer >= 1 and sigma < 5.0:
        gap = brute_force_score(PHIS, mu, sigma, fewer) - brute_force_score(PHIS, mu, sigma)
        assert np.abs(gap).max() > 1e-16
