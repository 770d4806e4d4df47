"""Conditional 1D temporal U-Net (Janner et al. 2022, Diffuser) with FiLM global conditioning.

Three down/up stages halve the horizon 32 -> 16 -> 8 -> 4; each stage has one residual
block (conv, GroupNorm, SiLU, FiLM, conv, GroupNorm, SiLU) whose FiLM scale and shift come
from the global conditioning vector, so the conditioning reaches every level.
"""

import torch
from torch import nn


class ResidualBlock1d(nn.Module):
    """(B, C_in, N) -> (B, C_out, N), modulated by cond (B, cond_dim)."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int):
        super().__init__()
        self.conv1 = nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2)
        self.norm1 = nn.GroupNorm(groups, c_out)
        self.film = nn.Linear(cond_dim, 2 * c_out)
        self.conv2 = nn.Conv1d(c_out, c_out, kernel, padding=kernel // 2)
        self.norm2 = nn.GroupNorm(groups, c_out)
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(cond).unsqueeze(-1).chunk(2, dim=1)  # (B, C_out, 1) each
        y = nn.functional.silu(self.norm1(self.conv1(h)))
        y = y * (1.0 + scale) + shift
        y = nn.functional.silu(self.norm2(self.conv2(y)))
        return y + self.skip(h)


class ConditionalUnet1D(nn.Module):
    """(B, C_in, N) features per pose + cond (B, cond_dim) -> (B, C_out, N); N divisible by 8."""

    def __init__(self, c_in, c_out, channels, cond_dim, kernel, groups):
        super().__init__()
        if len(channels) != 4:
            raise ValueError(f"channels needs 4 widths (horizon N, N/2, N/4, N/8), got {channels}")
        self.inp = nn.Conv1d(c_in, channels[0], kernel, padding=kernel // 2)
        self.down_blocks = nn.ModuleList(
            ResidualBlock1d(channels[i], channels[i], cond_dim, kernel, groups) for i in range(3)
        )
        self.downsample = nn.ModuleList(
            nn.Conv1d(channels[i], channels[i + 1], 3, stride=2, padding=1) for i in range(3)
        )
        self.mid = ResidualBlock1d(channels[3], channels[3], cond_dim, kernel, groups)
        self.upsample = nn.ModuleList(
            nn.ConvTranspose1d(channels[i + 1], channels[i], 4, stride=2, padding=1) for i in range(3)
        )
        self.up_blocks = nn.ModuleList(
            ResidualBlock1d(2 * channels[i], channels[i], cond_dim, kernel, groups) for i in range(3)
        )
        self.out = nn.Conv1d(channels[0], c_out, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.inp(h)  # (B, C0, N)
        skips = []
        for block, down in zip(self.down_blocks, self.downsample, strict=True):
            h = block(h, cond)
            skips.append(h)
            h = down(h)  # halves N
        h = self.mid(h, cond)  # (B, C3, N/8)
        for i in reversed(range(3)):
            h = self.upsample[i](h)  # doubles N
            h = self.up_blocks[i](torch.cat([h, skips[i]], dim=1), cond)
        return self.out(h)  # (B, C_out, N)
