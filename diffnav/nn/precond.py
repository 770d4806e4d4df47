"""EDM preconditioning (Karras et al. 2022, Table 1) around a raw network, on SE(2) poses.

Poses enter as v = f_in(x) = [x, y, cos phi, sin phi]. The translation part is plain EDM:
the raw net sees c_in * (x, y). The heading's unit vector is already bounded, so it enters
unscaled; c_skip and c_out apply to it like to the translation (at small sigma the wrapped
noise on the unit vector is ~sigma along the tangent; at large sigma c_skip -> 0 because
the noisy heading says nothing). D(v) = c_skip * v + c_out * F, and f_out takes
phi = atan2(sin, cos) of the predicted, unnormalized unit vector: the loss is the squared
error on all four components, so for headings it is the squared chordal distance, whose
minimizer atan2's to the circular mean of the posterior.
"""

import math

import torch
from torch import nn

SIGMA_FLOOR = 1e-5  # sigma is clamped here so that c_noise = ln(sigma) / 4 stays finite


def edm_coefficients(sigma: torch.Tensor, sigma_data: float):
    """c_skip, c_out, c_in, c_noise of EDM for noise levels sigma (any shape)."""
    var = sigma**2 + sigma_data**2
    c_skip = sigma_data**2 / var
    c_out = sigma * sigma_data / torch.sqrt(var)
    c_in = 1.0 / torch.sqrt(var)
    c_noise = torch.log(sigma) / 4.0
    return c_skip, c_out, c_in, c_noise


def pose_to_vector(x: torch.Tensor) -> torch.Tensor:
    """f_in: (x, y, phi) -> [x, y, cos phi, sin phi].  # (B, N, 3) -> (B, N, 4)"""
    return torch.cat([x[..., :2], torch.cos(x[..., 2:3]), torch.sin(x[..., 2:3])], dim=-1)


def vector_to_pose(v: torch.Tensor) -> torch.Tensor:
    """f_out: [x, y, c, s] -> (x, y, atan2(s, c)) with phi in (-pi, pi].  # (B, N, 4) -> (B, N, 3)"""
    phi = torch.atan2(v[..., 3:4], v[..., 2:3])
    phi = torch.where(phi <= -math.pi, phi + 2.0 * math.pi, phi)
    return torch.cat([v[..., :2], phi], dim=-1)


class EDMPrecond(nn.Module):
    """D(x; sigma | cond) = f_out(c_skip * f_in(x) + c_out * F(c_in-scaled f_in(x), c_noise, x | cond)).

    `net(x_in (B,N,4), c_noise (B,), x (B,N,3), *cond) -> (B,N,4)` also gets the raw noisy
    poses, where it samples map features and casts the LIDAR rays.
    """

    def __init__(self, net: nn.Module, sigma_data: float):
        super().__init__()
        self.net = net
        self.sigma_data = sigma_data

    def vector(self, x: torch.Tensor, sigma: torch.Tensor, *cond: torch.Tensor) -> torch.Tensor:
        """The denoised poses as [x, y, cos, sin] vectors (what the loss compares).  # (B, N, 4)"""
        sigma = sigma.clamp(min=SIGMA_FLOOR)
        c_skip, c_out, c_in, c_noise = edm_coefficients(sigma, self.sigma_data)
        v = pose_to_vector(x)  # (B, N, 4)
        x_in = torch.cat([c_in[:, None, None] * v[..., :2], v[..., 2:]], dim=-1)  # (B, N, 4)
        out = self.net(x_in, c_noise, x, *cond)  # (B, N, 4)
        return c_skip[:, None, None] * v + c_out[:, None, None] * out

    def forward(self, x: torch.Tensor, sigma: torch.Tensor, *cond: torch.Tensor) -> torch.Tensor:
        return vector_to_pose(self.vector(x, sigma, *cond))  # (B, N, 3)
