"""Pose distributions with exact denoisers (closed-form E[x0 | x]) that the sampler tests share."""

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from diffnav.se2 import wrap_angle


@dataclass
class PoseMixture:
    """Mixture of isotropic Gaussians in (x, y) times wrapped normals in phi, one pose at a time."""

    weights: np.ndarray  # (K,)
    means: np.ndarray  # (K, 3)
    std_xy: float
    std_phi: float

    def denoise(self, x, sigma, cond):
        """Exact denoiser: E[x0 | x] for (x, y); for phi its circle analogue by Tweedie's formula,
        D_phi = phi + sigma^2 d/dphi log p_sigma(phi), what a network trained on the paper's
        wrapped-normal score matching target learns."""
        assert x.dtype == np.float32 and sigma.dtype == np.float32 and sigma.shape == x.shape[:1]
        x = x.astype(np.float64)[..., None, :]  # (B, N, 1, 3)
        var = sigma.astype(np.float64)[:, None, None] ** 2  # (B, 1, 1)
        m = self.means  # (K, 3)
        s2, p2 = self.std_xy**2, self.std_phi**2
        # Translation: log-likelihood of x under component k and its posterior mean.
        log_like = -0.5 * ((x[..., :2] - m[:, :2]) ** 2).sum(-1) / (s2 + var) - np.log(s2 + var)  # (B, N, K)
        mean_xy = m[:, :2] + (s2 / (s2 + var))[..., None] * (x[..., :2] - m[:, :2])  # (B, N, K, 2)
        # Heading: a wrapped normal of variance p2 + sigma^2 per component, summed over wraps.
        unwrapped = x[..., 2:3] + 2 * np.pi * np.arange(-10, 11)  # (B, N, 1, W)
        total = (p2 + var)[..., None]  # (B, 1, 1, 1)
        log_a = -0.5 * (unwrapped - m[:, 2:3]) ** 2 / total - 0.5 * np.log(total)  # (B, N, K, W)
        log_like = log_like + logsumexp(log_a, axis=-1) + np.log(self.weights)
        a = np.exp(log_a - logsumexp(log_a, axis=-1, keepdims=True))
        score_k = (a * (m[:, 2:3] - unwrapped) / total).sum(-1)  # (B, N, K)
        r = np.exp(log_like - logsumexp(log_like, axis=-1, keepdims=True))  # (B, N, K)
        out_xy = (r[..., None] * mean_xy).sum(-2)
        out_phi = wrap_angle(x[..., 0, 2] + var[..., 0] * (r * score_k).sum(-1))
        return np.concatenate([out_xy, out_phi[..., None]], axis=-1).astype(np.float32)

    def nearest(self, poses):
        """Index of each pose's component (by wrapped distance) and the distance to it."""
        diff = poses[..., None, :] - self.means  # (B, N, K, 3)
        diff[..., 2] = wrap_angle(diff[..., 2])
        dist = np.linalg.norm(diff / np.array([self.std_xy, self.std_xy, self.std_phi]), axis=-1)
        return dist.argmin(-1), dist.min(-1)


def check_recovers(mix, samples, weight_tol=0.04):
    comp, dist = mix.nearest(samples.astype(np.float64))
    assert np.mean(dist < 4.0) > 0.98  # samples land on the modes (4 std in normalized units)
    fractions = np.bincount(comp.ravel(), minlength=len(mix.weights)) / comp.size
    np.testing.assert_allclose(fractions, mix.weights, atol=weight_tol)
    for k in range(len(mix.weights)):
        mine = samples[comp == k].astype(np.float64)
        np.testing.assert_allclose(mine[:, :2].mean(0), mix.means[k, :2], atol=0.3 * mix.std_xy)
        circ_mean = np.angle(np.mean(np.exp(1j * mine[:, 2])))
        assert abs(wrap_angle(circ_mean - mix.means[k, 2])) < 0.3 * mix.std_phi
        np.testing.assert_allclose(mine[:, :2].std(0), mix.std_xy, rtol=0.25)


TRANSLATIONS = PoseMixture(
    weights=np.array([0.5, 0.3, 0.2]),
    means=np.array([[-0.5, -0.5, 0.0], [0.6, 0.0, 1.5], [0.0, 0.7, -2.0]]),
    std_xy=0.05,
    std_phi=0.1,
)
# Headings on both sides of the seam: their Euclidean mean (0) is far from both.
HEADINGS = PoseMixture(
    weights=np.array([0.7, 0.3]),
    means=np.array([[0.0, 0.0, 2.9], [0.0, 0.0, -2.9]]),
    std_xy=0.05,
    std_phi=0.08,
)


def exact_gaussian_flow(x_start, mean, std, sigma_start):
    """The probability-flow ODE for N(mean, std^2) keeps (x - mean) / sqrt(std^2 + sigma^2) constant."""
    return mean + (x_start - mean) * std / np.sqrt(std**2 + sigma_start**2)
