"""Cheaper feature samplers for the exported denoisers (diffnav.nn's RayFeatures and
PointFeatures), export only: the same bilinear sampling, as one GridSample.

`sample_features(ray_endpoints(...))` took a quarter of an ONNX Runtime call at B = 512:
a Cos and a Sin per ray, then per bilinear corner a gather, a bounds mask and a weight,
each over (B, 64, C). A gather per corner without the masks (a zero-bordered table) still
spent 17% of the localizer's call in the four weight multiplies, which ONNX Runtime
broadcasts slowly over the short channel axis. Here the maps of a call are laid side by
side in one zero-bordered atlas and ONNX Runtime's GridSample does the bilinear sampling
(half the time of the gathers at B = 256); each point's map picks its tile, and clamping
pixel coordinates to the border keeps points far off the map in their own tile's zeros.
Ray directions come from the heading by the angle-addition formula (one Cos and Sin per
pose, one tiny MatMul). Same functions (tests/export checks them).
"""

import math

import torch
from torch import nn

from diffnav.constants import NUM_RAYS

BORDER = (2, 3)  # zero cells before / after each axis of a tile: pixels are clamped to [-2, size + 1]


def atlas_sample(features: torch.Tensor, map_index: torch.Tensor, u: torch.Tensor, v: torch.Tensor):
    """Bilinear features (zero outside the map) of map map_index[b] at pixel coordinates (u, v).

    features (M, C, S, S), map_index (B,), u, v (B, P) pixels in align_corners=False units
    (cell j spans [j - 0.5, j + 0.5] around its center), any value -> (B, P, C). Pixels are
    clamped into the tile's border first, so points far off the map read their own tile's zeros.
    """
    size = features.shape[-1]
    lo, hi = -float(BORDER[0]), size + (BORDER[1] - 2.0)  # [-2, S + 1]: every bilinear corner in the tile
    u, v = u.clamp(lo, hi), v.clamp(lo, hi)
    tile = size + sum(BORDER)
    padded = nn.functional.pad(features, (*BORDER, *BORDER))  # (M, C, T, T)
    atlas = padded.permute(1, 2, 0, 3).flatten(2)[None]  # (1, C, T, M * T): the tiles side by side
    width = atlas.shape[-1]
    x = (u + BORDER[0] + (map_index * tile)[:, None]) * (2.0 / width) + (1.0 / width - 1.0)  # (B, P), [-1, 1]
    y = (v + BORDER[0]) * (2.0 / tile) + (1.0 / tile - 1.0)
    grid = torch.stack([x, y], dim=-1)[None]  # (1, B, P, 2)
    out = nn.functional.grid_sample(atlas, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out[0].permute(1, 2, 0)  # (B, P, C)


class RayFeatureSampler(nn.Module):
    """diffnav.nn.localizer.RayFeatures on square maps of `size` cells: features at the ray endpoints."""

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

    def forward(self, features, map_index, pose, scan):
        """features (M, C, S, S), map_index (B,), pose (B, 3) noisy, scan (B, R) -> (B, R, C)."""
        half, rays = self.size / 2.0, scan.shape[1]
        heading = torch.cat([torch.cos(pose[:, 2:]), torch.sin(pose[:, 2:])], dim=-1)  # (B, 2)
        direction = heading @ self.rotate  # (B, 2R): pixel steps along u, then along v
        # (B, R) tensors throughout: ONNX Runtime broadcasts over short last axes very slowly.
        u = pose[:, :1] * half + (half - 0.5) + scan * direction[:, :rays]
        v = pose[:, 1:2] * half + (half - 0.5) + scan * direction[:, rays:]
        return atlas_sample(features, map_index, u, v)


class PointFeatureSampler(nn.Module):
    """diffnav.nn.joint.PointFeatures on square maps of `size` cells: features at world points."""

    def __init__(self, size: int):
        super().__init__()
        self.size = size

    def forward(self, features, map_index, points):
        """features (M, C, S, S), map_index (B,), points (B, P, 2) world x, y -> (B, P, C)."""
        half = self.size / 2.0
        u = points[..., 0] * half + (half - 0.5)  # (B, P)
        v = points[..., 1] * half + (half - 0.5)
        return atlas_sample(features, map_index, u, v)
