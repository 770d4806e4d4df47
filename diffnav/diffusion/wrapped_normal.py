"""Wrapped normal on SO(2): the heading's forward-noise law, its log-density and score.

p(phi | mu, sigma) = sum_k N(phi - mu + 2 pi k; 0, sigma^2) on (-pi, pi], truncated to
k in [-10, 10] as in the paper. With phi - mu first wrapped to (-pi, pi], each dropped
term is below exp(-440 pi^2 / (2 sigma^2)) times the largest kept one: < 1e-10 for
sigma <= 9.5, well above the default sigma_max = 2 (x 1.41 with the most churn). The
sampler's score keeps fewer terms at small sigma (`wraps_needed`): those the truncation
at 10 keeps above 1e-16 of the largest, so its result is the same to float64 rounding
at a third of the cost at the sigmas the sampler visits (<= 2.83).

Below EUCLIDEAN_SIGMA the score is the Euclidean one of the k = 0 term,
wrap(mu - phi) / sigma^2. The k = +-1 terms change the score by
2 pi / sigma^2 * exp(-2 pi (pi - |delta|) / sigma^2) (delta = wrap(phi - mu)); at
sigma = 0.5 and |delta| <= 5 sigma (all but 6e-7 of the probability) this is < 1.3e-6
in units of 1 / sigma, the scale of the sampler's step d = -sigma * score.
"""

import numpy as np
from scipy.special import logsumexp

from diffnav.se2 import wrap_angle

NUM_WRAPS = 10  # series over k in [-NUM_WRAPS, NUM_WRAPS]
EUCLIDEAN_SIGMA = 0.5  # below this the score uses the Euclidean approximation

_K = np.arange(-NUM_WRAPS, NUM_WRAPS + 1, dtype=np.float64)  # (K,)
LOG_TERM_FLOOR = np.log(1e-16)  # score_series drops the terms below this share of the largest


def wraps_needed(sigma: float) -> int:
    """The K <= NUM_WRAPS such that the terms |k| > K are below 1e-16 of the largest.

    With delta in [-pi, pi], term k is at most exp(-((2|k| - 1)^2 - 1) pi^2 / (2 sigma^2))
    of term 0, the largest; solve for the first |k| where that falls under the floor.
    """
    k = (np.sqrt(1.0 - 2.0 * LOG_TERM_FLOOR * (sigma / np.pi) ** 2) + 1.0) / 2.0  # the first dropped |k|
    return int(min(NUM_WRAPS, max(1, np.ceil(k) - 1)))


def _log_terms(phi, mu, sigma, wraps: int = NUM_WRAPS) -> tuple[np.ndarray, np.ndarray]:
    """Log of the series' terms k in [-wraps, wraps] (no normalizer) and their offsets
    delta + 2 pi k.  # 2 x (..., 2 wraps + 1)"""
    delta = wrap_angle(np.asarray(phi, np.float64) - np.asarray(mu, np.float64))
    sigma = np.asarray(sigma, np.float64)
    shifted = delta[..., None] + 2.0 * np.pi * _K[NUM_WRAPS - wraps : NUM_WRAPS + wraps + 1]  # (..., K)
    return -0.5 * (shifted / sigma[..., None]) ** 2, shifted


def log_prob(phi, mu, sigma) -> np.ndarray:
    """log p(phi | mu, sigma) of the wrapped normal, stable for any sigma (log-sum-exp)."""
    sigma = np.asarray(sigma, np.float64)
    log_terms, _ = _log_terms(phi, mu, sigma)
    return logsumexp(log_terms, axis=-1) - 0.5 * np.log(2.0 * np.pi * sigma**2)


def score_series(phi, mu, sigma) -> np.ndarray:
    """d/dphi log p(phi | mu, sigma) from the truncated series (softmax weights over k)."""
    sigma = np.asarray(sigma, np.float64)
    log_terms, shifted = _log_terms(phi, mu, sigma, wraps_needed(float(sigma.max(initial=0.0))))
    weights = np.exp(log_terms - log_terms.max(axis=-1, keepdims=True))  # (..., K), softmax numerator
    return -(weights * shifted).sum(axis=-1) / (weights.sum(axis=-1) * sigma**2)


def score_euclidean(phi, mu, sigma) -> np.ndarray:
    """The small-sigma approximation wrap(mu - phi) / sigma^2."""
    sigma = np.asarray(sigma, np.float64)
    return wrap_angle(np.asarray(mu, np.float64) - np.asarray(phi, np.float64)) / sigma**2


def score(phi, mu, sigma) -> np.ndarray:
    """The wrapped-normal score: series above EUCLIDEAN_SIGMA, Euclidean approximation below."""
    phi, mu, sigma = np.broadcast_arrays(
        np.asarray(phi, np.float64), np.asarray(mu, np.float64), np.asarray(sigma, np.float64)
    )
    small = sigma < EUCLIDEAN_SIGMA
    if small.all() or not small.any():  # one sigma per sampler step: evaluate one branch only
        return score_euclidean(phi, mu, sigma) if small.all() else score_series(phi, mu, sigma)
    return np.where(small, score_euclidean(phi, mu, sigma), score_series(phi, mu, sigma))


def denoising_target(phi_noisy, phi_clean, sigma) -> np.ndarray:
    """Heading target for the denoiser D_phi: phi_noisy + sigma^2 * score(phi_noisy; phi_clean, sigma).

    The paper's score matching on SO(2) in EDM's D form: its minimizer is
    phi + sigma^2 * d/dphi log p_sigma(phi) (Tweedie's formula on the circle), for which the
    sampler's heading step is the probability-flow ODE. Below ~0.5 it is phi_clean unwrapped
    next to phi_noisy; at large sigma it stays near phi_noisy, as the noise has erased the heading.
    The offset target - phi_noisy lies within [-pi, pi] (a softmax-weighted mean of
    wrap(phi_clean - phi_noisy) + 2 pi k), so a loss on wrap(D_phi - phi_noisy) against it
    works with a wrapped D_phi.
    """
    phi_noisy = np.asarray(phi_noisy, np.float64)
    return phi_noisy + np.asarray(sigma, np.float64) ** 2 * score_series(phi_noisy, phi_clean, sigma)


def sample_wrapped_normal(mu, sigma, rng: np.random.Generator) -> np.ndarray:
    """Forward noise on the circle: wrap(mu + sigma * eps), eps ~ N(0, 1)."""
    mu, sigma = np.broadcast_arrays(np.asarray(mu, np.float64), np.asarray(sigma, np.float64))
    return wrap_angle(mu + sigma * rng.standard_normal(mu.shape))
