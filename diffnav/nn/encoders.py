"""Map encoders: small dilated CNNs, (M, 1, 64, 64) occupancy -> (M, C, S, S) feature maps.

The paper uses the first layers of a ResNet-18 (8x8 features); on a CPU a strided stem
plus a few residual dilated 3x3 convs at S = 32 (or 16) is much cheaper, keeps sub-pixel
detail for localization and still sees ~30 pixels around each cell. Zero padding equals
free space outside the map; two coordinate channels let features depend on position
(the map border matters for planning).
"""

import torch
from torch import nn

from diffnav.constants import MAP_SIZE


class MapEncoder(nn.Module):
    """Occupancy raster -> one feature map; computed once per map and reused by every denoiser call."""

    def __init__(self, width: int, out_channels: int, out_size: int, dilations: tuple[int, ...]):
        super().__init__()
        if out_size not in (MAP_SIZE // 2, MAP_SIZE // 4):
            raise ValueError(f"out_size must be {MAP_SIZE // 2} or {MAP_SIZE // 4}, got {out_size}")
        coords = -1.0 + (torch.arange(MAP_SIZE) + 0.5) * (2.0 / MAP_SIZE)
        ys, xs = torch.meshgrid(coords, coords, indexing="ij")  # row i is y, column j is x
        self.register_buffer("coords", torch.stack([xs, ys])[None], persistent=False)  # (1, 2, 64, 64)
        stem = [nn.Conv2d(3, width, 3, stride=2, padding=1), nn.SiLU()]
        if out_size == MAP_SIZE // 4:
            stem += [nn.Conv2d(width, width, 3, stride=2, padding=1), nn.SiLU()]
        self.stem = nn.Sequential(*stem)
        self.blocks = nn.ModuleList(
            nn.Sequential(
                nn.Conv2d(width, width, 3, padding=d, dilation=d), nn.GroupNorm(4, width), nn.SiLU()
            )
            for d in dilations
        )
        self.head = nn.Conv2d(width, out_channels, 1)

    def forward(self, occupancy: torch.Tensor) -> torch.Tensor:
        coords = self.coords.expand(occupancy.shape[0], -1, -1, -1)  # (M, 2, 64, 64)
        h = self.stem(torch.cat([occupancy, coords], dim=1))  # (M, width, S, S)
        for block in self.blocks:
            h = h + block(h)
        return self.head(h)  # (M, C, S, S)


class LocalizerEncoder(nn.Module):
    """Encoder H of the localizer: occupancy -> (loc_features,)."""

    def __init__(self, config):
        super().__init__()
        self.loc = MapEncoder(config.enc_width, config.loc_channels, config.loc_size, config.enc_dilations)

    def forward(self, occupancy: torch.Tensor) -> tuple[torch.Tensor]:
        return (self.loc(occupancy),)


class JointEncoder(nn.Module):
    """Encoders H and G of the joint model: occupancy -> (loc_features, plan_features)."""

    def __init__(self, config):
        super().__init__()
        loc = config.loc
        self.loc = MapEncoder(loc.enc_width, loc.loc_channels, loc.loc_size, loc.enc_dilations)
        self.plan = MapEncoder(
            config.plan_width, config.plan_channels, config.plan_size, config.plan_dilations
        )

    def forward(self, occupancy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.loc(occupancy), self.plan(occupancy)
