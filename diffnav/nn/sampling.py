"""Bilinear sampling of per-map feature tensors at world points, and LIDAR ray endpoints.

`sample_features` equals `F.grid_sample(features[map_index], grid, align_corners=False,
padding_mode="zeros")` with grid x = world x, grid y = world y (DESIGN's raster layout),
but gathers only the 4 corner cells of each point from the flattened features instead of
copying a whole feature map per sample: with B = 512 poses on one map that copy would
cost more than the denoiser itself. Points outside the map get zero features.
"""

import math

import torch

from diffnav.constants import NUM_RAYS


def sample_features(features: torch.Tensor, map_index: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Features of map `map_index[b]` at world points (x, y) in [-1, 1]^2.

    features (M, C, H, W), map_index (B,) int64, points (B, P, 2) -> (B, P, C).
    """
    num_maps, channels, height, width = features.shape
    table = features.permute(0, 2, 3, 1).reshape(num_maps * height * width, channels)  # (M*H*W, C)
    # Pixel coordinates of align_corners=False; clamping keeps far-away points finite for floor().
    u = ((points[..., 0] + 1.0) * width - 1.0).mul(0.5).clamp(-2.0, width + 1.0)  # (B, P)
    v = ((points[..., 1] + 1.0) * height - 1.0).mul(0.5).clamp(-2.0, height + 1.0)
    u0, v0 = torch.floor(u), torch.floor(v)
    du, dv = (u - u0).unsqueeze(-1), (v - v0).unsqueeze(-1)  # (B, P, 1)
    u0, v0 = u0.long(), v0.long()
    base = (map_index * (height * width)).view(-1, 1)  # (B, 1)
    out = 0.0
    for cu, cv, weight in (
        (u0, v0, (1 - du) * (1 - dv)),
        (u0 + 1, v0, du * (1 - dv)),
        (u0, v0 + 1, (1 - du) * dv),
        (u0 + 1, v0 + 1, du * dv),
    ):
        inside = ((cu >= 0) & (cu < width) & (cv >= 0) & (cv < height)).unsqueeze(-1)  # (B, P, 1)
        index = base + cv.clamp(0, height - 1) * width + cu.clamp(0, width - 1)  # (B, P)
        corner = table[index.reshape(-1)].view(*index.shape, channels)  # (B, P, C)
        out = out + corner * (weight * inside.to(weight.dtype))
    return out


def ray_endpoints(pose: torch.Tensor, scan: torch.Tensor) -> torch.Tensor:
    """Where each ray ends if the robot stood at `pose`: xy + range * [cos, sin](phi + 2*pi*k/R).

    pose (B, 3), scan (B, R) normalized ranges (no hit = NO_HIT_RANGE, outside the map) -> (B, R, 2).
    """
    num_rays = scan.shape[-1]
    if num_rays != NUM_RAYS:
        raise ValueError(f"scan must have {NUM_RAYS} ranges, got {num_rays}")
    angles = torch.arange(num_rays, dtype=pose.dtype, device=pose.device) * (2.0 * math.pi / num_rays)
    theta = pose[:, 2:3] + angles  # (B, R)
    return pose[:, None, :2] + scan.unsqueeze(-1) * torch.stack([torch.cos(theta), torch.sin(theta)], -1)
