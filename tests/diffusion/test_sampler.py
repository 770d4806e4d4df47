"""The sampler against exact denoisers of known distributions (closed-form E[x0 | x])."""

from dataclasses import replace

import numpy as np
import pytest
from pose_mixtures import HEADINGS, TRANSLATIONS, PoseMixture, check_recovers, exact_gaussian_flow

from diffnav.diffusion.edm import EDMSchedule, sigma_steps
from diffnav.diffusion.sampler import Churn, Solver, sample, solve, warm_start


@pytest.mark.parametrize(
    "solver, steps",
    [
        (Solver("heun"), 18),
        (Solver("euler"), 60),
        (Solver("heun", churn=Churn(S_churn=10.0, S_min=0.01, S_max=1.0, S_noise=1.003)), 18),
        (Solver("heun", lower_order_final=True), 18),
        (Solver("heun", lower_order_final=True, stop_at_sigma_min=True), 18),
        (Solver("dpmpp_2m_sde", eta=1.0), 30),
        (Solver("dpmpp_2m_sde", eta=0.0), 30),
    ],
    ids=["heun", "euler", "heun-churn", "heun-euler-last", "heun-stop-sigma-min", "dpmpp-2m-sde", "dpmpp-2m"],
)
@pytest.mark.parametrize("mix", [TRANSLATIONS, HEADINGS], ids=["translations", "headings"])
def test_sampler_recovers_mixture(mix, solver, steps):
    # sigma_max = 4: the marginal of these concentrated headings is uniform there (to 3e-4),
    # as the prior assumes; at the default 2 it is only for data with uniform headings.
    sigmas = sigma_steps(steps, EDMSchedule(sigma_max=4.0))
    rng = np.random.default_rng(0)
    samples = sample(mix.denoise, {}, (1500, 2, 3), sigmas, rng, solver)
    assert samples.dtype == np.float32 and samples.shape == (1500, 2, 3)
    assert samples[..., 2].min() > -np.pi and samples[..., 2].max() <= np.pi
    check_recovers(mix, samples)


def test_heun_beats_euler_at_equal_steps():
    gauss = PoseMixture(weights=np.ones(1), means=np.array([[0.3, -0.2, 1.0]]), std_xy=0.2, std_phi=0.1)
    schedule = EDMSchedule()
    rng = np.random.default_rng(3)
    x_start = rng.standard_normal((200, 1, 3)) * schedule.sigma_max
    exact = exact_gaussian_flow(x_start[..., :2], gauss.means[0, :2], gauss.std_xy, schedule.sigma_max)

    def error(heun):
        out = solve(
            gauss.denoise, {}, x_start, sigma_steps(20, schedule), rng, Solver("heun" if heun else "euler")
        )
        return np.abs(out[..., :2] - exact).max()

    assert error(True) < 0.3 * error(False)
    assert error(True) < 0.02


@pytest.mark.parametrize(
    "solver", [Solver(churn=Churn(S_churn=5.0)), Solver("dpmpp_2m_sde")], ids=["churn", "sde"]
)
def test_same_seed_same_samples(solver):
    sigmas = sigma_steps(8)
    a, b, c = (
        sample(TRANSLATIONS.denoise, {}, (16, 4, 3), sigmas, np.random.default_rng(seed), solver)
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
    out = sample(denoise, {"tag": "map-7"}, (5, 32, 3), sigmas, np.random.default_rng(0), Solver("heun"))
    np.testing.assert_array_equal(out, 0.0)
    assert {c[:5] for c in calls} == {((5, 32, 3), "float32", (5,), "float32", "map-7")}
    # Heun: two denoiser calls per step except the last, which lands on D's output.
    assert len(calls) == 2 * 4 - 1
    assert [c[5] for c in calls[::2]] == pytest.approx(sigmas[:-1], rel=1e-6)
    # lower_order_final: the step into sigma_min is an Euler step, one call fewer, none at
    # sigma_min but the last (D's output).
    calls.clear()
    sample(
        denoise,
        {"tag": "map-7"},
        (5, 32, 3),
        sigmas,
        np.random.default_rng(0),
        Solver(lower_order_final=True),
    )
    assert len(calls) == 2 * 4 - 2
    assert [c[5] for c in calls] == pytest.approx(sigmas[[0, 1, 1, 2, 2, 3]], rel=1e-6)


def _calls(solver: Solver, sigmas: np.ndarray, x_start: np.ndarray) -> tuple[list, np.ndarray]:
    """(sigma, x) of every denoiser call of a deterministic run, and its output."""
    asked = []

    def counting(x, sigma, cond):
        asked.append((float(sigma[0]), x.copy()))
        return TRANSLATIONS.denoise(x, sigma, cond)

    return asked, solve(counting, {}, x_start, sigmas, np.random.default_rng(0), solver)


def test_stop_at_sigma_min_returns_the_poses_the_last_call_would_denoise():
    sigmas = sigma_steps(5)
    x_start = np.random.default_rng(1).standard_normal((64, 2, 3)) * sigmas[0]
    full = Solver(lower_order_final=True)
    asked, out = _calls(replace(full, stop_at_sigma_min=True), sigmas, x_start)
    assert [a[0] for a in asked] == pytest.approx(sigmas[[0, 1, 1, 2, 2, 3, 3]], rel=1e-6)  # 7 calls
    asked_full, _ = _calls(full, sigmas, x_start)
    assert [a[0] for a in asked_full] == pytest.approx(sigmas[[0, 1, 1, 2, 2, 3, 3, 4]], rel=1e-6)
    # The full run's last call gets the poses at sigma_min: what the stopped run returns.
    np.testing.assert_allclose(out, asked_full[-1][1], atol=1e-6)
    # One sigma above 0 (one step from noise, a one-step warm start): the call is kept.
    one = sigma_steps(1)
    asked_one, out_one = _calls(replace(full, stop_at_sigma_min=True), one, x_start)
    assert [a[0] for a in asked_one] == pytest.approx(one[:1])
    expected = TRANSLATIONS.denoise(x_start.astype(np.float32), np.full(64, one[0], np.float32), {})
    np.testing.assert_allclose(out_one, expected, atol=1e-5)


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
    with pytest.raises(ValueError, match="method"):
        Solver("ddim")
    with pytest.raises(ValueError, match="churn"):
        Solver("dpmpp_2m_sde", churn=Churn(S_churn=1.0))


def _two_path_denoiser(means: np.ndarray, std: float):
    """The exact E[x0 | x] of an equal mixture of isotropic Gaussians over whole paths.  # means (K, N, 3)"""

    def denoise(x, sigma, cond):
        x = np.asarray(x, dtype=np.float64)  # (B, N, 3)
        var = std**2 + float(sigma[0]) ** 2
        d2 = ((x[:, None] - means[None]) ** 2).sum(axis=(2, 3))  # (B, K)
        r = np.exp(-(d2 - d2.min(axis=1, keepdims=True)) / (2 * var))
        r /= r.sum(axis=1, keepdims=True)
        shrunk = means[None] + std**2 / var * (x[:, None] - means[None])  # (B, K, N, 3)
        return (r[..., None, None] * shrunk).sum(axis=1)

    return denoise


@pytest.mark.parametrize("solver", [Solver("heun", lower_order_final=True), Solver("dpmpp_2m_sde")])
def test_known_start_samples_the_conditional(solver):
    # Two paths: one starts at a and goes north, the other starts at b and goes south.
    a, b = np.array([-0.5, 0.0, 0.0]), np.array([0.5, 0.0, 0.0])
    means = np.array([[a, a + [0.0, 0.4, 0.0]], [b, b + [0.0, -0.4, 0.0]]])  # (2, 2, 3)
    denoise = _two_path_denoiser(means, 0.05)
    sigmas = sigma_steps(20, EDMSchedule(sigma_max=2.0))
    free = sample(denoise, {}, (400, 2, 3), sigmas, np.random.default_rng(0), solver)
    north = free[:, 1, 1] > 0.2
    assert 0.35 < north.mean() < 0.65  # unconditioned: both paths
    fixed = sample(denoise, {}, (400, 2, 3), sigmas, np.random.default_rng(0), solver, start=a)
    assert np.abs(fixed[:, 0] - a).max() < 1e-5  # the start is the known one ...
    # ... and most paths the one that starts there: replacement is not exact conditioning (the
    # other poses commit at high sigma on their own noise); the engine keeps usable paths only.
    assert (fixed[:, 1, 1] > 0.2).mean() > 0.75
    assert np.abs(np.median(fixed[:, 1, :2], axis=0) - [-0.5, 0.4]).max() < 0.05
