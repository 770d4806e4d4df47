"""DPM-Solver++(2M) SDE (Lu et al. 2022, "DPM-Solver++"; the form of k-diffusion's
`sample_dpmpp_2m_sde`, midpoint variant) on poses: one denoiser call per step.

In lambda = -log sigma with step h = log(sigma / sigma_next), each step is exact for the
linear part of the SDE and treats the denoiser as locally linear in lambda, so its output
is extrapolated from the last two calls (second order for the price of one call):

    a     = (sigma_next / sigma) * exp(-eta * h)
    D_hat = D + (D - D_prev) / (2 r),  r = h_prev / h      (D alone on the first step)
    x     = a * x + (1 - a) * D_hat + sigma_next * sqrt(1 - exp(-2 eta h)) * eps

eta = 0 is the 2M ODE solver; eta = 1 draws fresh the share of the noise that an ancestral
step would (the stochastic counterpart of EDM's churn, at half the denoiser calls of Heun).
Headings: x - D_hat is pose_steps.displacement (the wrapped-normal score on the circle) and
D_hat's extrapolation uses the wrapped difference, so every update stays on the circle.
"""

import numpy as np

from diffnav.diffusion.pose_steps import Denoiser, add_noise, denoise_at, displacement
from diffnav.se2 import wrap_angle


def _extrapolate(denoised: np.ndarray, previous: np.ndarray, weight: float) -> np.ndarray:
    """D + weight * (D - D_prev), the heading difference taken on the circle.  # (B, N, 3)"""
    diff = denoised - previous
    diff[..., 2] = wrap_angle(diff[..., 2])
    out = denoised + weight * diff
    out[..., 2] = wrap_angle(out[..., 2])
    return out


def dpmpp_2m_sde(
    denoise: Denoiser,
    cond: dict,
    x: np.ndarray,
    sigmas: np.ndarray,
    rng: np.random.Generator,
    eta: float = 1.0,
) -> np.ndarray:
    """Integrate x (B, N, 3) at sigmas[0] down the decreasing sigmas to sigmas[-1] (0, or sigma_min
    with fresh noise of that std in the last step).  # (B, N, 3)"""
    if eta < 0.0:
        raise ValueError(f"eta must be >= 0, got {eta}")
    x = np.array(x, dtype=np.float64)
    previous, h_prev = None, None
    for sigma, sigma_next in zip(sigmas[:-1], sigmas[1:], strict=True):
        denoised = denoise_at(denoise, x, sigma, cond)
        if sigma_next == 0.0:
            x = denoised
            break
        h = np.log(sigma / sigma_next)
        target = denoised if previous is None else _extrapolate(denoised, previous, 0.5 * h / h_prev)
        a = sigma_next / sigma * np.exp(-eta * h)
        x = x - (1.0 - a) * displacement(x, target, sigma)
        x[..., 2] = wrap_angle(x[..., 2])
        if eta > 0.0:
            x = add_noise(x, sigma_next * np.sqrt(-np.expm1(-2.0 * eta * h)), rng)
        previous, h_prev = denoised, h
    x[..., 2] = wrap_angle(x[..., 2])
    return x.astype(np.float32)
