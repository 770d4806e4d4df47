"""The samplers' entry points (`sample` from noise, `warm_start` from a previous solution)
and EDM's solver (Euler or Heun, optional churn) for poses (x, y, phi), in numpy.

Written against `denoise(x, sigma, cond) -> x0_hat` with x (B, N, 3), sigma (B,) and
cond a dict of the remaining model inputs (docs/DESIGN.md), so the same code drives the
torch model in training-time evaluation and an ONNX Runtime session in the server.
A `Solver` names how a run integrates: EDM's solver here, or DPM-Solver++(2M) SDE
(diffnav.diffusion.dpm_solver). The EDM solver follows NVlabs/edm's `edm_sampler`:
translations follow the EDM ODE dx/dsigma = (x - D) / sigma; headings live on the
circle, dphi/dsigma = -sigma * score(phi; mean = D_phi, sigma) with the wrapped-normal
score (diffnav.diffusion.pose_steps), and every update wraps phi. The step to sigma = 0
returns the denoiser's output, which is what the Euler step gives for translations (and
for headings below EUCLIDEAN_SIGMA).
"""

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from diffnav.diffusion.dpm_solver import dpmpp_2m_sde
from diffnav.diffusion.edm import EDMSchedule, sigma_steps
from diffnav.diffusion.pose_steps import Denoiser, add_noise, denoise_at, displacement
from diffnav.se2 import wrap_angle

METHODS = ("heun", "euler", "dpmpp_2m_sde")


@dataclass(frozen=True)
class Churn:
    """EDM's stochastic sampling: raise sigma by a factor (1 + gamma) with fresh noise before a step."""

    S_churn: float = 0.0  # total churn of a run: gamma = min(S_churn / num_steps, sqrt(2) - 1)
    S_min: float = 0.0  # churn only at steps with S_min <= sigma <= S_max
    S_max: float = float("inf")  # upper end of that sigma range
    S_noise: float = 1.0  # scale of the fresh noise (slightly > 1 offsets the denoiser's shrinkage)


@dataclass(frozen=True)
class Solver:
    """How one run integrates the reverse process (a bundle's `SamplerDefaults.solver_for(steps)`)."""

    method: str = "heun"  # "heun" (2 denoiser calls per step) | "euler" (1) | "dpmpp_2m_sde" (1)
    churn: Churn | None = None  # EDM churn before each heun/euler step (None: the deterministic ODE)
    eta: float = 1.0  # dpmpp_2m_sde: how much of each step's noise is drawn fresh (0: the 2M ODE solver)
    # heun: an Euler step on the last interval before sigma = 0, as DPM-Solver's lower_order_final:
    # a Heun correction there asks the denoiser at sigma_min, far below the sigmas it trained on.
    lower_order_final: bool = False
    # End at the last sigma above 0 (sigma_min) without the final denoiser call, as diffusers'
    # final_sigmas_type="sigma_min": the poses keep noise of std sigma_min (0.002, 1/16 of a pixel).
    # A run with one sigma above 0 (one step from noise, a warm start) still makes its call.
    stop_at_sigma_min: bool = False

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"solver method must be one of {METHODS}, got {self.method!r}")
        if self.churn is not None and self.method == "dpmpp_2m_sde":
            raise ValueError("churn applies to the EDM solver (heun, euler) only")


def _edm(denoise, cond, x, sigmas, rng, heun: bool, churn: Churn | None, euler_to: float) -> np.ndarray:
    """EDM's solver (Euler or Heun steps, churn before each step in churn's sigma range); steps that
    end at `euler_to` are Euler steps.  # (B, N, 3)"""
    num_steps = len(sigmas) - 1
    for t_cur, t_next in zip(sigmas[:-1], sigmas[1:], strict=True):
        t_hat = t_cur
        if churn is not None and churn.S_min <= t_cur <= churn.S_max:
            t_hat = t_cur * (1.0 + min(churn.S_churn / num_steps, np.sqrt(2.0) - 1.0))
            x = add_noise(x, churn.S_noise * np.sqrt(t_hat**2 - t_cur**2), rng)
        denoised = denoise_at(denoise, x, t_hat, cond)
        if t_next == 0.0:
            return denoised
        d_cur = displacement(x, denoised, t_hat) / t_hat  # dx/dsigma
        x_next = x + (t_next - t_hat) * d_cur
        x_next[..., 2] = wrap_angle(x_next[..., 2])
        if heun and t_next != euler_to:  # 2nd-order correction with the direction at the end of the step
            d_prime = displacement(x_next, denoise_at(denoise, x_next, t_next, cond), t_next) / t_next
            x_next = x + (t_next - t_hat) * 0.5 * (d_cur + d_prime)
            x_next[..., 2] = wrap_angle(x_next[..., 2])
        x = x_next
    return x


def solve(
    denoise: Denoiser,
    cond: dict,
    x: np.ndarray,
    sigmas: np.ndarray,
    rng: np.random.Generator,
    solver: Solver = Solver(),
) -> np.ndarray:
    """Integrate noisy poses x at sigmas[0] down the decreasing sigmas to sigmas[-1] = 0 (or to
    sigmas[-2], solver.stop_at_sigma_min).  # (B, N, 3)"""
    sigmas = np.asarray(sigmas, dtype=np.float64)
    if sigmas.ndim != 1 or len(sigmas) < 2 or sigmas[-1] != 0.0 or (sigmas[1:] >= sigmas[:-1]).any():
        raise ValueError("sigmas must be a strictly decreasing 1-D sequence ending in 0")
    x = np.array(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] != 3:
        raise ValueError(f"poses must have shape (B, N, 3), got {x.shape}")
    if solver.stop_at_sigma_min and len(sigmas) > 2:
        sigmas = sigmas[:-1]  # ends at sigma_min
    if solver.method == "dpmpp_2m_sde":
        return dpmpp_2m_sde(denoise, cond, x, sigmas, rng, eta=solver.eta)
    last = sigmas[-1] if sigmas[-1] > 0.0 else sigmas[-2]  # the last sigma above 0
    euler_to = last if solver.lower_order_final else -1.0  # (-1: none)
    x = _edm(denoise, cond, x, sigmas, rng, solver.method == "heun", solver.churn, euler_to)
    x[..., 2] = wrap_angle(x[..., 2])
    return x.astype(np.float32)


def sample(
    denoise: Denoiser,
    cond: dict,
    shape: tuple[int, int, int],
    sigmas: np.ndarray,
    rng: np.random.Generator,
    solver: Solver = Solver(),
    start: np.ndarray | None = None,
) -> np.ndarray:
    """Draw poses from the prior and denoise them.  # (B, N, 3)

    Prior: positions N(0, sigma_max^2); headings uniform on the circle, the exact marginal
    at any sigma for data whose headings are uniform (robots face any way) and, for any
    data, within exp(-sigma_max^2 / 2) of the wrapped normal (0.14 at sigma_max = 2).

    `start` (3,) or (B, 3): a known first pose (a localized robot), imputed: the first pose
    starts there and the denoiser's estimate of it is replaced by it at every call, so it
    stays there (x - D = 0) and the rest of the path is denoised around it (inpainting by
    replacement, Song et al. 2021, App. I.2). The model sees the start clean at every sigma:
    on the joint model that gives more collision-free paths from the start than the start
    noised along (floor plans 25% vs 14% of 64 samples, circles 82% vs 68%; docs/notes).
    """
    x = np.empty(shape)
    x[..., :2] = float(sigmas[0]) * rng.standard_normal((*shape[:-1], 2))
    x[..., 2] = wrap_angle(rng.uniform(-np.pi, np.pi, shape[:-1]))
    if start is not None:
        start = np.broadcast_to(np.asarray(start, dtype=np.float64), (shape[0], 3))  # (B, 3)
        x[:, 0] = start
        denoise = _imputing(denoise, start)
    return solve(denoise, cond, x, sigmas, rng, solver)


def _imputing(denoise: Denoiser, start: np.ndarray) -> Denoiser:
    """The denoiser with its first pose's estimate replaced by the known one.  # start (B, 3)"""

    def imputed(x, sigma, cond):
        denoised = np.array(denoise(x, sigma, cond), dtype=np.float64)  # (B, N, 3)
        denoised[:, 0] = start
        return denoised

    return imputed


def warm_start(
    denoise: Denoiser,
    cond: dict,
    x_prev: np.ndarray,
    sigma_start: float,
    num_steps: int,
    schedule: EDMSchedule,
    rng: np.random.Generator,
    solver: Solver = Solver(),
) -> np.ndarray:
    """Re-plan from a previous solution: noise it to sigma_start and run num_steps back to 0.

    A small sigma_start keeps the previous mode (no mode switches between replans) while
    letting the denoiser correct the path to the new scan and pose.  # (B, N, 3)
    """
    if not schedule.sigma_min < sigma_start:
        raise ValueError(f"sigma_start must exceed sigma_min={schedule.sigma_min}, got {sigma_start}")
    sigmas = _warm_sigmas(num_steps, schedule, float(sigma_start))
    x = add_noise(np.array(x_prev, dtype=np.float64), float(sigma_start), rng)
    return solve(denoise, cond, x, sigmas, rng, solver)


@lru_cache(maxsize=32)
def _warm_sigmas(num_steps: int, schedule: EDMSchedule, sigma_start: float) -> np.ndarray:
    """A warm start's noise levels, shared read-only: a session asks for the same ones on every
    replan.  # (num_steps + 1,)"""
    sigmas = sigma_steps(num_steps, replace(schedule, sigma_max=sigma_start))
    sigmas.flags.writeable = False
    return sigmas
