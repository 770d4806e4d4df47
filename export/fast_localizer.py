"""A cheaper ray-endpoint sampler for the localizer branch (diffnav.nn.localizer.RayFeatures), export only.

`sample_features(ray_endpoints(...))` took a quarter of an ONNX Runtime call at B = 512:
a Cos and a Sin per ray, then per bilinear corner a gather, a bounds mask and a weight,
each over (B, 64, C). Here the ray directions come from the heading by the angle-addition
formula (one Cos and Sin per pose, one tiny MatMul), the world -> pixel transform is
folded into constants, the feature table gets a zero border so that no corner needs a
mask or a clamped index. Same function (tests/export checks it).
"""

import math

import torch
from torch import nn

from diffnav.constants import NUM_RAYS

BORDER = (2, 3)  # zero cells before / after each axis: pixel coordinates are clamped to [-2, size + 1]


class RayFeatureSampler(nn.Module):
    """Bilinear features (align_corners=False, zero outside) of a square map at the ray endpoints."""

    def __init__(self, size: int, num_rays: int = NUM_RAYS):
        super().__init__()
        self.size = size
        angles = torch.arange(num_rays, dtype=torch.float32) * (2.0 * math.pi / num_rays)  # (R,)
        half = size / 2.0
        # [cos phi, sin phi] @ rotate -> ray directions in pixels: (u, v) = half * (cos, sin)(phi + angle).
        rotate = torch.stack(
            [
                torch.cat([torch.cos(angles), torch.sin(angles)]),
                torch.cat([-torch.sin(angles), torch.cos(angles)]),
            ]
        )
        self.register_buffer("rotate", rotate * half)  # (2, 2R)
        self.padded = size + sum(BORDER)  # cells per side of the bordered table
        self.corners = (0, 1, self.padded, self.padded + 1)  # index offsets of the 4 bilinear corners

    def forward(self, features, map_index, pose, scan):
        """features (M, C, S, S), map_index (B,), pose (B, 3) noisy, scan (B, R) -> (B, R, C)."""
        channels, half, rays = features.shape[1], self.size / 2.0, scan.shape[1]
        heading = torch.cat([torch.cos(pose[:, 2:]), torch.sin(pose[:, 2:])], dim=-1)  # (B, 2)
        direction = heading @ self.rotate  # (B, 2R): pixel steps along u, then along v
        # (B, R) tensors throughout: ONNX Runtime broadcasts over short last axes very slowly.
        u = (pose[:, :1] * half + (half - 0.5) + scan * direction[:, :rays]).clamp(-2.0, self.size + 1.0)
        v = (pose[:, 1:2] * half + (half - 0.5) + scan * direction[:, rays:]).clamp(-2.0, self.size + 1.0)
        u0, v0 = torch.floor(u), torch.floor(v)
        du, dv = u - u0, v - v0  # (B, R)
        # Exact in float32: cells < 2^24.
        cell = v0 * self.padded + u0 + (BORDER[0] * (self.padded + 1))  # (B, R)
        index = cell.long() + (map_index * self.padded**2)[:, None]  # (B, R) top-left corner
        table = nn.functional.pad(features, (*BORDER, *BORDER)).permute(0, 2, 3, 1).reshape(-1, channels)
        out = 0.0
        for offset, weight in zip(
            self.corners, ((1 - du) * (1 - dv), du * (1 - dv), (1 - du) * dv, du * dv), strict=True
        ):
            out = out + table[index + offset] * weight[..., None]  # (B, R, C)
        return out
