"""Joint localization and planning model (paper section III) on CPU-sized networks.

f = f_out(F(f_in(T, E) | f_cond(t, O, G))): the U-Net sees every noisy pose with the
planning features G(E) sampled there. Calibration showed that ray-endpoint features
squeezed into a small FiLM vector learn paths but not localization, and a first version
of this model that added a localizer branch's output to the U-Net's first pose still
learned neither localization nor reaching the goal in 4k steps. So here:

- the first pose is denoised by a localizer branch alone (the localizer's MLP on
  [pose 1, ray-endpoint features, ranges, sigma]; it starts from a trained localizer via
  `init_from_localizer`), trained by the first pose's loss only: its hidden state and
  output reach the U-Net through a stop-gradient, so path gradients cannot erode it;
- the U-Net denoises poses 2..N, conditioned by FiLM on [goal, sigma, branch hidden
  state, branch output] at every block, with the goal also appended to every pose;
- the last pose's position is the goal (conditioning by replacement, as Diffuser
  inpaints start and goal): expert paths end exactly there; in the U-Net's input the
  branch's denoised start and the goal replace the noisy end poses, so it can join both.
"""

import torch
from torch import nn

from diffnav.nn.config import JointConfig
from diffnav.nn.encoders import JointEncoder
from diffnav.nn.layers import SigmaEmbedding, pose_features
from diffnav.nn.localizer import LocalizerBranch, LocalizerModel
from diffnav.nn.precond import EDMPrecond, edm_coefficients, pose_to_vector
from diffnav.nn.sampling import sample_features
from diffnav.nn.unet1d import ConditionalUnet1D


class PointFeatures(nn.Module):
    """Planning features at each noisy pose's position (no weights; like RayFeatures, a module
    so that export can swap in an equivalent sampler, diffnav_export.fast_sampling)."""

    def forward(self, plan_features, map_index, points):
        """features (M, C, H, W), map_index (B,), points (B, N, 2) -> (B, N, C)."""
        return sample_features(plan_features, map_index, points)


class JointNet(nn.Module):
    """Raw network F of the joint model in EDMPrecond's calling convention."""

    def __init__(self, config: JointConfig):
        super().__init__()
        self.branch = LocalizerBranch(config.loc)
        self.points = PointFeatures()
        self.embed = SigmaEmbedding(config.emb_dim)
        cond_in = 4 + config.emb_dim + config.loc.width + 4
        self.cond = nn.Sequential(
            nn.Linear(cond_in, config.cond_dim), nn.SiLU(), nn.Linear(config.cond_dim, config.cond_dim)
        )
        c_in = 4 + config.plan_channels + 4  # pose, local map features, goal
        self.input_bias = nn.Linear(config.cond_dim, c_in)
        self.unet = ConditionalUnet1D(c_in, 4, config.channels, config.cond_dim, config.kernel, config.groups)
        self.sigma_data = config.sigma_data

    def forward(self, x_in, c_noise, x, scan, goal, map_index, loc_features, plan_features):
        """x_in (B, N, 4), c_noise (B,), x (B, N, 3) noisy, scan (B, R), goal (B, 3), map_index (B,)."""
        first, hidden = self.branch(
            x_in[:, 0], c_noise, x[:, 0], scan, map_index, loc_features
        )  # (B, 4), (B, W)
        goal_in = pose_features(goal)  # (B, 4)
        cond = self.cond(torch.cat([goal_in, self.embed(c_noise), hidden.detach(), first.detach()], dim=-1))
        local = self.points(plan_features, map_index, x[..., :2])  # (B, N, Cp)
        # Inpainting of the U-Net's input: the branch's denoised start replaces the noisy first pose
        # and the goal position the noisy last one, so the path can join both ends.
        c_skip, c_out, c_in, _ = edm_coefficients(torch.exp(4.0 * c_noise), self.sigma_data)
        start = c_skip[:, None] * pose_to_vector(x[:, :1])[:, 0] + c_out[:, None] * first.detach()  # (B, 4)
        start_in = torch.cat([c_in[:, None] * start[:, :2], start[:, 2:]], dim=-1)
        end_in = torch.cat([c_in[:, None] * goal[:, :2], x_in[:, -1, 2:]], dim=-1)
        x_in = torch.cat([start_in[:, None], x_in[:, 1:-1], end_in[:, None]], dim=1)  # (B, N, 4)
        h = torch.cat([x_in, local, goal_in[:, None].expand(-1, x.shape[1], -1)], dim=-1)  # (B, N, 8 + Cp)
        h = h + self.input_bias(cond)[:, None]
        out = self.unet(h.transpose(1, 2), cond).transpose(1, 2)  # (B, N, 4)
        return torch.cat([first[:, None], out[:, 1:]], dim=1)


class JointDenoiser(EDMPrecond):
    """The denoiser graph with its inputs spelled out (torch.export and ONNX see named inputs)."""

    def vector(self, x, sigma, scan, goal, map_index, loc_features, plan_features):
        """EDMPrecond.vector with the last position replaced by the goal's.  # (B, N, 4)"""
        d = super().vector(x, sigma, scan, goal, map_index, loc_features, plan_features)
        last = torch.cat([goal[:, None, :2], d[:, -1:, 2:]], dim=-1)  # (B, 1, 4)
        return torch.cat([d[:, :-1], last], dim=1)

    def forward(self, x, sigma, scan, goal, map_index, loc_features, plan_features):
        return super().forward(x, sigma, scan, goal, map_index, loc_features, plan_features)


class JointModel(nn.Module):
    """m.encoder(occ) -> (loc, plan); m.denoiser(x, sigma, scan, goal, map_index, loc/plan features)."""

    kind = "joint"
    input_names = ("x", "sigma", "scan", "goal", "map_index", "loc_features", "plan_features")  # graph inputs

    def __init__(self, config: JointConfig):
        super().__init__()
        self.config = config
        self.encoder = JointEncoder(config)
        self.denoiser = JointDenoiser(JointNet(config), config.sigma_data)

    def init_from_localizer(self, localizer: LocalizerModel) -> None:
        """Start encoder H and the branch from a trained localizer (same LocalizerConfig)."""
        if localizer.config != self.config.loc:
            raise ValueError("the localizer's config differs from this joint model's `loc` config")
        self.encoder.loc.load_state_dict(localizer.encoder.loc.state_dict())
        self.denoiser.net.branch.load_state_dict(localizer.denoiser.net.branch.state_dict())

    def localizer_parameters(self) -> list[nn.Parameter]:
        """Encoder H and the first-pose branch: what `init_from_localizer` sets (and training may freeze)."""
        return [*self.encoder.loc.parameters(), *self.denoiser.net.branch.parameters()]
