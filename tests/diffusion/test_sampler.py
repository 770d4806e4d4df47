"""The sampler against exact denoisers of known distributions (closed-form E[x0 | x])."""

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.special import logsumexp

from diffnav.diffusion.edm import EDMSchedule, sigma_steps
from diffnav.diffusion.sampler import Churn, sample, solve, warm_start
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


@pytest.mark.parametrize(
    "heun, steps, churn",
    [
        (True, 18, None),
        (False, 60, None),
        (True, 18, Churn(S_churn=10.0, S_min=0.01, S_max=1.0, S_noise=1.003)),
    ],
)
@pytest.mark.parametrize("mix", [TRANSLATIONS, HEADINGS], ids=["translations", "headings"])
def test_sampler_recovers_mixture(mix, heun, steps, churn):
    # sigma_max = 4: the marginal of these concentrated headings is uniform there (to 3e-4),
    # as the prior assumes; at the default 2 it is only for data with uniform headings.
    sigmas = sigma_steps(steps, EDMSchedule(sigma_max=4.0))
    rng = np.random.default_rng(0)
    samples = sample(mix.denoise, {}, (1500, 2, 3), sigmas, rng, heun=heun, churn=churn)
    assert samples.dtype == np.float32 and samples.shape == (1500, 2, 3)
    assert samples[..., 2].min() > -np.pi and samples[..., 2].max() <= np.pi
    check_recovers(mix, samples)


def exact_gaussian_flow(x_start, mean, std, sigma_start):
    """The probability-flow ODE for N(mean, std^2) keeps (x - mean) / sqrt(std^2 + sigma^2) constant."""
    return mean + (x_start - mean) * std / np.sqrt(std**2 + sigma_start**2)


def test_heun_beats_euler_at_equal_steps():
    gauss = PoseMixture(weights=np.ones(1), means=np.array([[0.3, -0.2, 1.0]]), std_xy=0.2, std_phi=0.1)
    schedule = EDMSchedule()
    rng = np.random.default_rng(3)
    x_start = rng.standard_normal((200, 1, 3)) * schedule.sigma_max
    exact = exact_gaussian_flow(x_start[..., :2], gauss.means[0, :2], gauss.std_xy, schedule.sigma_max)

    def error(heun):
        out = solve(gauss.denoise, {}, x_start, sigma_steps(20, schedule), rng, heun=heun)
        return np.abs(out[..., :2] - exact).max()

    assert error(True) < 0.3 * error(False)
    assert error(True) < 0.02


def test_same_seed_same_samples():
    sigmas = sigma_steps(8)
    churn = Churn(S_churn=5.0)
    a, b, c = (
        sample(TRANSLATIONS.denoise, {}, (16, 4, 3), sigmas, np.random.default_rng(seed), churn=churn)
        for seed in (7, 7, 8)
    )
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.01


def test_denoiser_gets_batched_float32_inputs_and_cond():
    calls = []

    def denoise(x, sigma, cond):
        calls.append((x.shape, str(x.dtype), sigma.shape, str(sigma.dtype), cond["tag"], float(sigma[0])))
        return np.zeros_like(x)

    sigmas = sigma_steps(4)
    out = sample(denoise, {"tag": "map-7"}, (5, 32, 3), sigmas, np.random.default_rng(0), heun=True)
    np.testing.assert_array_equal(out, 0.0)
    assert {c[:5] for c in calls} == {((5, 32, 3), "float32", (5,), "float32", "map-7")}
    # Heun: two denoiser calls per step except the last, which lands on D's output.
    assert len(calls) == 2 * 4 - 1
    assert [c[5] for c in calls[::2]] == pytest.approx(sigmas[:-1], rel=1e-6)


def test_warm_start_keeps_the_previous_mode():
    two_modes = PoseMixture(
        weights=np.array([0.5, 0.5]),
        means=np.array([[-0.5, 0.0, 3.0], [0.5, 0.0, -1.0]]),
        std_xy=0.05,
        std_phi=0.1,
    )
    previous = np.tile(np.array([-0.48, 0.02, -3.1]), (300, 1, 1))  # near mode 0, across the seam
    rng = np.random.default_rng(5)
    out = warm_start(two_modes.denoise, {}, previous, 0.2, 4, EDMSchedule(), rng)
    comp, dist = two_modes.nearest(out.astype(np.float64))
    assert np.all(comp == 0) and np.mean(dist < 4.0) > 0.98
    # Noising all the way up forgets the previous path: both modes come back.
    cold = warm_start(two_modes.denoise, {}, previous, 4.0, 15, EDMSchedule(), rng)
    assert 0.3 < np.mean(two_modes.nearest(cold.astype(np.float64))[0] == 0) < 0.7


def test_bad_inputs_raise():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        sample(TRANSLATIONS.denoise, {}, (4, 3), sigma_steps(3), rng)
    with pytest.raises(ValueError):
        sample(TRANSLATIONS.denoise, {}, (4, 1, 3), np.array([1.0, 2.0, 0.0]), rng)
    with pytest.raises(ValueError):
        warm_start(TRANSLATIONS.denoise, {}, np.zeros((4, 1, 3)), 0.001, 3, EDMSchedule(), rng)
    with pytest.raises(ValueError):
        sample(lambda x, s, c: x[:, :1], {}, (4, 2, 3), sigma_steps(3), rng)
