"""EDM (Karras et al. 2022) noise schedule and preconditioning, in numpy.

This module is the one documented place for the formulas: the torch side
(diffnav.nn / diffnav.train) reimplements `precond` and `loss_weight` in torch and is
tested against these functions.

Defaults, for poses whose positions lie in [-1, 1]^2 and headings on (-pi, pi]:

- sigma_data = 0.5: the EDM default, close to the std of a position uniform on [-1, 1]
  (1/sqrt(3) = 0.58); one value for all channels keeps c_skip/c_out/c_in scalars per sample.
- sigma_max = 2.0: the prior N(0, 2^2) still covers the whole map (std sqrt(4 + 1/3)
  against 2, a 4% mismatch), and the network has seen such noise in training (2.0 is 1.6
  P_std above P_mean; 4.0 would be 2.2, where only 1.6% of training sigmas lie). At the
  product's default of 5 Heun steps the first step then lands at sigma 0.61 instead of
  1.13. Measured on 64 held-out circle scenes with the joint model (64 samples, KDE):
  success at 5 steps 62.5% with sigma_max 2 against 25.0% with 4; at 15 steps 65.6%
  against 75.0% (the cost of this choice); the localizer at 10 steps is unchanged (76.6%
  of 128 scenes within 2% either way). Headings start uniform on the circle
  (diffnav.diffusion.sampler.sample), not from a wrapped normal with sigma 2, which is not
  quite uniform (first Fourier coefficient exp(-2) = 0.14).
- sigma_min = 0.002: 1/20 of the 2% position tolerance (0.04) and 1/16 of a pixel
  (0.03125); the last step goes from sigma_min to 0 by returning the denoiser's output.
- P_mean = -1.2, P_std = 1.2: ln(sigma) ~ N(-1.2, 1.2^2) puts 95% of training sigmas in
  [0.03, 3.2], from a pixel (where the 2% tolerance is decided) to beyond pi (where the
  heading has become uniform).
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EDMSchedule:
    """Noise levels of training and sampling (defaults justified in the module docstring)."""

    sigma_min: float = 0.002  # smallest nonzero noise level of the sampler
    sigma_max: float = 2.0  # noise level of the prior N(0, sigma_max^2) the sampler starts from
    sigma_data: float = 0.5  # assumed std of the clean data, sets the preconditioning
    rho: float = 7.0  # time-step exponent: larger spends more steps at small sigma
    P_mean: float = -1.2  # mean of ln(sigma) for training noise levels
    P_std: float = 1.2  # std of ln(sigma) for training noise levels

    def __post_init__(self):
        if not 0.0 < self.sigma_min < self.sigma_max:
            raise ValueError(f"need 0 < sigma_min < sigma_max, got {self.sigma_min}, {self.sigma_max}")
        if self.sigma_data <= 0.0 or self.rho <= 0.0 or self.P_std <= 0.0:
            raise ValueError("sigma_data, rho and P_std must be positive")


def sigma_steps(num_steps: int, schedule: EDMSchedule = EDMSchedule()) -> np.ndarray:
    """Sampler noise levels sigma_max -> sigma_min spaced with rho, then 0.  # (num_steps + 1,)"""
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    lo, hi = schedule.sigma_min ** (1.0 / schedule.rho), schedule.sigma_max ** (1.0 / schedule.rho)
    frac = np.arange(num_steps) / max(num_steps - 1, 1)  # one step: sigma_max straight to 0
    sigmas = (hi + frac * (lo - hi)) ** schedule.rho
    return np.append(sigmas, 0.0)


def precond(sigma, sigma_data: float = 0.5):
    """EDM preconditioning: D(x; sigma) = c_skip * x + c_out * F(c_in * x; c_noise).

    c_skip and c_out make D's training target for F unit-variance at every sigma; c_in
    gives F unit-variance inputs. Returns (c_skip, c_out, c_in, c_noise), each shaped like sigma.
    """
    sigma = np.asarray(sigma, dtype=np.float64)
    total = sigma**2 + sigma_data**2
    c_skip = sigma_data**2 / total
    c_out = sigma * sigma_data / np.sqrt(total)
    c_in = 1.0 / np.sqrt(total)
    c_noise = np.log(sigma) / 4.0
    return c_skip, c_out, c_in, c_noise


def loss_weight(sigma, sigma_data: float = 0.5) -> np.ndarray:
    """lambda(sigma) = 1 / c_out^2: weights ||D - x0||^2 so that F's loss has unit scale."""
    sigma = np.asarray(sigma, dtype=np.float64)
    return (sigma**2 + sigma_data**2) / (sigma * sigma_data) ** 2
