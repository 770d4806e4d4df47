"""EDM schedule, preconditioning and loss weight against their defining properties."""

import numpy as np
import pytest

from diffnav.diffusion.edm import EDMSchedule, loss_weight, precond, sigma_steps


@pytest.mark.parametrize("num_steps", [1, 2, 5, 15, 50])
def test_sigma_steps_endpoints_and_spacing(num_steps):
    schedule = EDMSchedule()
    sigmas = sigma_steps(num_steps, schedule)
    assert sigmas.shape == (num_steps + 1,)
    assert sigmas[0] == pytest.approx(schedule.sigma_max) and sigmas[-1] == 0.0
    assert np.all(np.diff(sigmas) < 0)
    if num_steps > 1:
        assert sigmas[-2] == pytest.approx(schedule.sigma_min)
        # Karras et al. eq. 5: sigma^(1/rho) is linear in the step index.
        roots = sigmas[:-1] ** (1.0 / schedule.rho)
        np.testing.assert_allclose(np.diff(roots), np.full(num_steps - 1, np.diff(roots).mean()), rtol=1e-9)


def test_larger_rho_spends_more_steps_at_small_sigma():
    low, high = sigma_steps(10, EDMSchedule(rho=1.0)), sigma_steps(10, EDMSchedule(rho=7.0))
    assert np.sum(high[:-1] < 0.1) > np.sum(low[:-1] < 0.1)


def test_bad_schedules_raise():
    with pytest.raises(ValueError):
        EDMSchedule(sigma_min=1.0, sigma_max=0.5)
    with pytest.raises(ValueError):
        EDMSchedule(sigma_data=0.0)
    with pytest.raises(ValueError):
        sigma_steps(0)


SIGMAS = np.geomspace(1e-3, 100.0, 25)


@pytest.mark.parametrize("sigma_data", [0.5, 1.0])
def test_precond_identities(sigma_data):
    c_skip, c_out, c_in, c_noise = precond(SIGMAS, sigma_data)
    # Unit-variance network input for x = x0 + n, Var(x0) = sigma_data^2, Var(n) = sigma^2.
    np.testing.assert_allclose(c_in**2 * (SIGMAS**2 + sigma_data**2), 1.0, rtol=1e-12)
    # Unit-variance training target (x0 - c_skip x) / c_out (Karras et al. appendix B.6).
    target_var = ((1 - c_skip) ** 2 * sigma_data**2 + c_skip**2 * SIGMAS**2) / c_out**2
    np.testing.assert_allclose(target_var, 1.0, rtol=1e-12)
    np.testing.assert_allclose(c_noise, np.log(SIGMAS) / 4.0)
    np.testing.assert_allclose(loss_weight(SIGMAS, sigma_data), 1.0 / c_out**2, rtol=1e-12)
    # Small sigma: D is the identity; large sigma: D is the network's output alone.
    assert c_skip[0] == pytest.approx(1.0, abs=1e-5) and c_skip[-1] < 1e-4


def test_ideal_network_output_gives_exact_denoiser_and_unit_target():
    rng = np.random.default_rng(0)
    sigma_data, sigma = 0.5, 0.7
    x0 = sigma_data * rng.standard_normal(200_000)
    x = x0 + sigma * rng.standard_normal(x0.shape)
    c_skip, c_out, c_in, _ = precond(sigma, sigma_data)
    ideal_f = (x0 - c_skip * x) / c_out
    np.testing.assert_allclose(c_skip * x + c_out * ideal_f, x0, atol=1e-12)
    assert np.std(ideal_f) == pytest.approx(1.0, rel=0.01)
    assert np.std(c_in * x) == pytest.approx(1.0, rel=0.01)
    # For Gaussian data the skip path alone is the Bayes denoiser E[x0 | x] = c_skip x.
    assert np.mean((c_skip * x - x0) ** 2) < np.mean((0.9 * c_skip * x - x0) ** 2)
    assert np.mean((c_skip * x - x0) ** 2) < np.mean((1.1 * c_skip * x - x0) ** 2)
