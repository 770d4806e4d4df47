"""Torch preconditioning and loss against the numpy formulas of diffnav.diffusion.edm."""

import numpy as np
import torch

from diffnav.diffusion.edm import loss_weight, precond
from diffnav.nn.loss import EDMLoss
from diffnav.nn.precond import EDMPrecond, edm_coefficients, pose_to_vector, vector_to_pose


def test_coefficients_agree_with_numpy_edm():
    sigma = np.exp(np.linspace(np.log(0.002), np.log(80.0), 50))
    for sigma_data in (0.5, 0.3):
        got = edm_coefficients(torch.tensor(sigma), sigma_data)
        want = precond(sigma, sigma_data)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g.numpy(), w, rtol=1e-12)
        np.testing.assert_allclose(
            EDMLoss(sigma_data=sigma_data).weight(torch.tensor(sigma)).numpy(),
            loss_weight(sigma, sigma_data),
            rtol=1e-12,
        )


class Affine(torch.nn.Module):
    """A raw 'network' F = a * x_in + b, to check D = c_skip * v + c_out * F(c_in-scaled v)."""

    def forward(self, x_in, c_noise, x):
        return 0.5 * x_in + 0.1 * c_noise[:, None, None]


def test_precond_composes_skip_and_scaled_input():
    torch.manual_seed(0)
    x = torch.cat([torch.rand(4, 3, 2) * 2 - 1, torch.rand(4, 3, 1) * 6 - 3], -1).double()
    sigma = torch.tensor([0.01, 0.3, 1.0, 4.0], dtype=torch.float64)
    d = EDMPrecond(Affine(), 0.5).vector(x, sigma)
    c_skip, c_out, c_in, c_noise = precond(sigma.numpy(), 0.5)
    v = np.concatenate([x[..., :2].numpy(), np.cos(x[..., 2:].numpy()), np.sin(x[..., 2:].numpy())], -1)
    v_in = v.copy()
    v_in[..., :2] *= c_in[:, None, None]  # the unit heading vector enters unscaled
    want = c_skip[:, None, None] * v + c_out[:, None, None] * (0.5 * v_in + 0.1 * c_noise[:, None, None])
    np.testing.assert_allclose(d.numpy(), want, rtol=1e-12)


def test_pose_vector_round_trip_wraps_to_half_open_interval():
    phi = torch.tensor([-np.pi, -3.0, 0.0, 2.0, np.pi, 7.0], dtype=torch.float64)
    x = torch.stack([torch.zeros_like(phi), torch.ones_like(phi), phi], -1)[None]  # (1, 6, 3)
    back = vector_to_pose(pose_to_vector(x))
    wrapped = np.pi - np.mod(np.pi - phi.numpy(), 2 * np.pi)
    np.testing.assert_allclose(back[0, :, 2].numpy(), wrapped, atol=1e-12)
    assert (back[..., 2] > -np.pi).all() and (back[..., 2] <= np.pi).all()
    # f_out of an unnormalized unit vector keeps only its direction
    np.testing.assert_allclose(vector_to_pose(torch.tensor([[[0.0, 0.0, 0.0, 3.0]]]))[0, 0, 2], np.pi / 2)


def test_forward_noise_wraps_headings_and_keeps_translation_gaussian():
    x0 = torch.zeros(20000, 1, 3)
    x0[..., 2] = 3.0
    loss = EDMLoss()
    sigma = torch.full((20000,), 0.5)
    noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(0))
    x = loss.add_noise(x0, sigma, noise)
    assert (x[..., 2] >= -np.pi).all() and (x[..., 2] < np.pi).all()
    np.testing.assert_allclose(
        torch.cos(x[..., 2] - 3.0).numpy(), torch.cos(0.5 * noise[..., 2]).numpy(), atol=1e-5
    )
    np.testing.assert_allclose(x[..., :2].std().item(), 0.5, rtol=0.02)


def test_loss_is_weighted_chordal_error():
    x0 = torch.tensor([[[0.2, -0.1, 0.5]]])
    target = pose_to_vector(x0)
    denoised = target + torch.tensor([[[0.1, 0.0, 0.0, 0.2]]])
    sigma = torch.tensor([0.7])
    got = EDMLoss().per_pose(denoised, x0, sigma)
    want = loss_weight(0.7) * (0.1**2 + 0.2**2) / 4
    np.testing.assert_allclose(got.item(), want, rtol=1e-6)
