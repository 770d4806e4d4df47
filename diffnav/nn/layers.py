"""Small building blocks shared by the localizer and the joint model."""

import math

import torch
from torch import nn


class SigmaEmbedding(nn.Module):
    """Sinusoidal features of c_noise = ln(sigma) / 4 (about [-1.6, 1.1] over the schedule)."""

    def __init__(self, dim: int, max_freq: float = 100.0):
        super().__init__()
        freqs = torch.exp(torch.linspace(0.0, math.log(max_freq), dim // 2))  # (dim/2,)
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, c_noise: torch.Tensor) -> torch.Tensor:
        angle = c_noise[:, None] * self.freqs  # (B, dim/2)
        return torch.cat([torch.cos(angle), torch.sin(angle)], dim=-1)  # (B, dim)


class ResidualMLPBlock(nn.Module):
    """Pre-norm residual block: h + W2 SiLU(W1 LN(h))."""

    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.fc1 = nn.Linear(width, width)
        self.fc2 = nn.Linear(width, width)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.fc2(torch.nn.functional.silu(self.fc1(self.norm(h))))


def pose_features(pose: torch.Tensor) -> torch.Tensor:
    """Goal / clean pose (x, y, phi) -> [x, y, cos phi, sin phi].  # (..., 3) -> (..., 4)"""
    return torch.cat([pose[..., :2], torch.cos(pose[..., 2:3]), torch.sin(pose[..., 2:3])], dim=-1)
