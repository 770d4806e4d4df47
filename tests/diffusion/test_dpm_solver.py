"""DPM-Solver++(2M) SDE against closed forms: the Gaussian probability-flow ODE (eta = 0), its
order, the SDE's marginals, one denoiser call per step, and headings across the seam."""

import numpy as np
import pytest
from pose_mixtures import HEADINGS, PoseMixture, check_recovers, exact_gaussian_flow

from diffnav.diffusion.dpm_solver import dpmpp_2m_sde
from diffnav.diffusion.edm import EDMSchedule, sigma_steps
from diffnav.diffusion.sampler import Solver, sample, solve

GAUSS = PoseMixture(weights=np.ones(1), means=np.array([[0.3, -0.2, 1.0]]), std_xy=0.2, std_phi=0.1)


def _ode_error(steps: int, rng) -> float:
    schedule = EDMSchedule()
    x_start = np.random.default_rng(3).standard_normal((200, 1, 3)) * schedule.sigma_max
    exact = exact_gaussian_flow(x_start[..., :2], GAUSS.means[0, :2], GAUSS.std_xy, schedule.sigma_max)
    out = dpmpp_2m_sde(GAUSS.denoise, {}, x_start, sigma_steps(steps, schedule), rng, eta=0.0)
    return float(np.abs(out[..., :2] - exact).max())


def test_eta_zero_follows_the_probability_flow_at_second_order():
    rng = np.random.default_rng(0)
    errors = [_ode_error(n, rng) for n in (10, 20, 40)]
    assert errors[2] < 0.01
    # Second order: doubling the steps cuts the error about four times (first order: two).
    assert errors[0] / errors[1] > 3.0 and errors[1] / errors[2] > 3.0


def test_sde_marginal_of_a_gaussian_has_the_data_spread():
    # With fresh noise at every step the samples are draws of N(mean, std^2), not a transport
    # of the prior draws: their spread matches the data's, and two seeds give other points.
    sigmas = sigma_steps(40, EDMSchedule())
    a = sample(GAUSS.denoise, {}, (4000, 1, 3), sigmas, np.random.default_rng(1), Solver("dpmpp_2m_sde"))
    np.testing.assert_allclose(a[:, 0, :2].mean(0), GAUSS.means[0, :2], atol=0.02)
    np.testing.assert_allclose(a[:, 0, :2].std(0), GAUSS.std_xy, rtol=0.08)
    circ = np.angle(np.mean(np.exp(1j * a[:, 0, 2])))
    assert abs(circ - GAUSS.means[0, 2]) < 0.02


def test_one_denoiser_call_per_step_at_the_schedule_sigmas():
    calls = []

    def denoise(x, sigma, cond):
        calls.append(float(sigma[0]))
        return np.zeros_like(x)

    sigmas = sigma_steps(6)
    out = solve(denoise, {}, np.ones((3, 4, 3)), sigmas, np.random.default_rng(0), Solver("dpmpp_2m_sde"))
    assert len(calls) == 6 and calls == pytest.approx(sigmas[:-1], rel=1e-6)
    np.testing.assert_array_equal(out, 0.0)  # the last step lands on D's output


def test_headings_across_the_seam():
    sigmas = sigma_steps(30, EDMSchedule(sigma_max=4.0))
    samples = sample(
        HEADINGS.denoise, {}, (1500, 2, 3), sigmas, np.random.default_rng(2), Solver("dpmpp_2m_sde")
    )
    assert samples[..., 2].min() > -np.pi and samples[..., 2].max() <= np.pi
    check_recovers(HEADINGS, samples)


def test_negative_eta_is_refused():
    with pytest.raises(ValueError, match="eta"):
        dpmpp_2m_sde(
            GAUSS.denoise, {}, np.zeros((1, 1, 3)), sigma_steps(3), np.random.default_rng(0), eta=-0.1
        )
