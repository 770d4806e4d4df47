"""What every solver of the reverse process shares on poses (x, y, phi): fresh noise, one
denoiser call, and the displacement x - D with the heading on the circle.

Translations follow the EDM ODE dx/dsigma = (x - D) / sigma. Headings live on the circle:
their displacement is -sigma^2 * score(phi; mean = D_phi, sigma) with the wrapped-normal
score, which is wrap(phi - D_phi) below EUCLIDEAN_SIGMA; so a solver written for
x = D + displacement works on both, as long as it wraps phi after every update.
"""

from collections.abc import Callable

import numpy as np

from diffnav.diffusion.wrapped_normal import score
from diffnav.se2 import wrap_angle

Denoiser = Callable[[np.ndarray, np.ndarray, dict], np.ndarray]


def add_noise(x: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """x + sigma * eps with the heading wrapped (forward noise on R^2 x SO(2)).  # (B, N, 3)"""
    x = x + sigma * rng.standard_normal(x.shape)
    x[..., 2] = wrap_angle(x[..., 2])
    return x


def denoise_at(denoise: Denoiser, x: np.ndarray, sigma: float, cond: dict) -> np.ndarray:
    """D(x; sigma | cond) as float64, with sigma broadcast over the batch.  # (B, N, 3)"""
    sigma_batch = np.full(x.shape[0], sigma, dtype=np.float32)  # (B,)
    denoised = np.array(denoise(x.astype(np.float32), sigma_batch, cond), dtype=np.float64)  # own copy
    if denoised.shape != x.shape:
        raise ValueError(f"denoise returned shape {denoised.shape}, expected {x.shape}")
    return denoised


def displacement(x: np.ndarray, denoised: np.ndarray, sigma: float) -> np.ndarray:
    """x - D for translations, -sigma^2 * score(phi; D_phi, sigma) for headings.  # (B, N, 3)"""
    delta = x - denoised
    delta[..., 2] = -(sigma**2) * score(x[..., 2], denoised[..., 2], sigma)
    return delta
