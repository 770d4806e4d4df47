"""Localization model: an MLP denoiser of one pose conditioned on ray-endpoint features.

Paper section IV-B: features of the localization map H(E) are sampled where the LIDAR
rays would end if the robot stood at the noisy pose, and concatenated to the pose input;
a consistent pose puts every endpoint on an obstacle boundary. The same branch denoises
the first pose inside the joint model (diffnav.nn.joint).
"""

from dataclasses import replace

import torch
from torch import nn

from diffnav.constants import NO_HIT_RANGE, NUM_RAYS
from diffnav.nn.config import LocalizerConfig
from diffnav.nn.encoders import LocalizerEncoder
from diffnav.nn.layers import ResidualMLPBlock, SigmaEmbedding
from diffnav.nn.precond import EDMPrecond
from diffnav.nn.sampling import ray_endpoints, sample_features


class RayFeatures(nn.Module):
    """Localization features at the endpoints of the rays cast from each noisy pose (no weights).

    A module of its own so that export can swap in an equivalent sampler that ONNX Runtime
    runs faster (diffnav_export.fast_sampling) without touching the branch's weights.
    """

    def forward(self, loc_features, map_index, pose, scan):
        """features (M, C, H, W), map_index (B,), pose (B, 3), scan (B, R) -> (B, R, C)."""
        return sample_features(loc_features, map_index, ray_endpoints(pose, scan))


class LocalizerBranch(nn.Module):
    """[c_in-scaled pose, ray-endpoint features, ranges, sigma embedding] -> (F (B, 4), hidden (B, width))."""

    def __init__(self, config: LocalizerConfig):
        super().__init__()
        self.embed = SigmaEmbedding(config.emb_dim)
        self.rays = RayFeatures()
        in_dim = 4 + NUM_RAYS * config.loc_channels + NUM_RAYS + config.emb_dim
        self.inp = nn.Linear(in_dim, config.width)
        self.blocks = nn.Sequential(*(ResidualMLPBlock(config.width) for _ in range(config.depth)))
        self.norm = nn.LayerNorm(config.width)
        self.out = nn.Linear(config.width, 4)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x_in, c_noise, pose, scan, map_index, loc_features):
        """x_in (B, 4), c_noise (B,), pose (B, 3) noisy, scan (B, R), map_index (B,), features (M,C,H,W)."""
        rays = self.rays(loc_features, map_index, pose, scan)  # (B, R, Cl)
        ranges = scan.clamp(0.0, NO_HIT_RANGE) * (1.0 / NO_HIT_RANGE)  # (B, R), tells hits from misses
        h = torch.cat([x_in, rays.flatten(1), ranges, self.embed(c_noise)], dim=-1)
        h = self.blocks(torch.nn.functional.silu(self.inp(h)))  # (B, width)
        h = self.norm(h)
        return self.out(h), h


class LocalizerNet(nn.Module):
    """Raw network F of the localizer in EDMPrecond's calling convention (N = 1 pose)."""

    def __init__(self, config: LocalizerConfig):
        super().__init__()
        self.branch = LocalizerBranch(config)

    def forward(self, x_in, c_noise, x, scan, map_index, loc_features):
        out, _ = self.branch(x_in[:, 0], c_noise, x[:, 0], scan, map_index, loc_features)
        return out[:, None]  # (B, 1, 4)


class LocalizerDenoiser(EDMPrecond):
    """The denoiser graph with its inputs spelled out (torch.export and ONNX see named inputs)."""

    def forward(self, x, sigma, scan, map_index, loc_features):
        return super().forward(x, sigma, scan, map_index, loc_features)


class LocalizerModel(nn.Module):
    """m.encoder(occupancy) -> (loc_features,); m.denoiser(x, sigma, scan, map_index, loc_features)."""

    kind = "localizer"
    input_names = ("x", "sigma", "scan", "map_index", "loc_features")  # denoiser graph inputs, in order

    def __init__(self, config: LocalizerConfig):
        super().__init__()
        self.config = config
        self.encoder = LocalizerEncoder(config)
        self.denoiser = LocalizerDenoiser(LocalizerNet(config), config.sigma_data)

    def init_from_teacher(self, teacher: "LocalizerModel") -> None:
        """Start from a trained localizer with at least as many residual blocks: its encoder, input
        and output layers and its first `depth` blocks (the student of diffnav.train's distillation;
        dropping the later blocks of a residual MLP keeps most of what it computes)."""
        if (
            replace(teacher.config, depth=self.config.depth) != self.config
            or teacher.config.depth < self.config.depth
        ):
            raise ValueError("the teacher must have this config with at least as many residual blocks")
        self.encoder.load_state_dict(teacher.encoder.state_dict())
        ours, theirs = self.denoiser.net.branch, teacher.denoiser.net.branch
        for name in ("inp", "norm", "out"):
            getattr(ours, name).load_state_dict(getattr(theirs, name).state_dict())
        for mine, its in zip(ours.blocks, theirs.blocks[: self.config.depth], strict=True):
            mine.load_state_dict(its.state_dict())
