"""EDM denoising loss on SE(2) poses (Karras et al. 2022, section 5).

sigma ~ LogNormal(P_mean, P_std); translations get Gaussian noise, headings the wrapped
(same Gaussian, then wrap) forward noise; the weight (sigma^2 + sigma_data^2) /
(sigma * sigma_data)^2 makes every sigma's loss O(1). The error is measured on
[x, y, cos phi, sin phi]: squared Euclidean on positions, squared chordal on headings.
"""

from dataclasses import dataclass

import torch

from diffnav.nn.precond import pose_to_vector


@dataclass
class EDMLoss:
    """Samples sigmas and noise and scores a denoiser against clean poses."""

    P_mean: float = -1.2  # mean of ln(sigma) during training (EDM default)
    P_std: float = 1.2  # std of ln(sigma) during training
    sigma_data: float = 0.5  # must match the preconditioning's sigma_data

    def sample_noise(self, x0: torch.Tensor, generator: torch.Generator | None = None):
        """sigma (B,) and the unit noise (B, N, 3) for clean poses x0 (B, N, 3)."""
        sigma = torch.exp(
            self.P_mean + self.P_std * torch.randn(x0.shape[0], generator=generator, device=x0.device)
        )
        noise = torch.randn(x0.shape, generator=generator, device=x0.device)
        return sigma, noise

    @staticmethod
    def add_noise(x0: torch.Tensor, sigma: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Forward process: Gaussian on x, y; wrapped Gaussian on phi.  # (B, N, 3)"""
        x = x0 + sigma[:, None, None] * noise
        phi = torch.remainder(x[..., 2:3] + torch.pi, 2.0 * torch.pi) - torch.pi
        return torch.cat([x[..., :2], phi], dim=-1)

    def weight(self, sigma: torch.Tensor) -> torch.Tensor:
        return (sigma**2 + self.sigma_data**2) / (sigma * self.sigma_data) ** 2

    def per_pose(self, denoised_vector: torch.Tensor, x0: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """Weighted squared error of each pose; denoised_vector (B, N, 4) from EDMPrecond.vector.  # (B, N)"""
        return self.per_pose_to(denoised_vector, pose_to_vector(x0), sigma)

    def per_pose_to(
        self, denoised_vector: torch.Tensor, target: torch.Tensor, sigma: torch.Tensor
    ) -> torch.Tensor:
        """The same against any target vector (B, N, 4): the clean poses', or a teacher's D.  # (B, N)"""
        err = (denoised_vector - target).square().mean(dim=-1)  # (B, N)
        return self.weight(sigma)[:, None] * err

    def __call__(self, denoised_vector: torch.Tensor, x0: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """The training loss: mean of `per_pose`."""
        return self.per_pose(denoised_vector, x0, sigma).mean()
