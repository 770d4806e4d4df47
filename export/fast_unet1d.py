"""The 1D U-Net of diffnav.nn.unet1d in channels-last layout, for the exported graph only.

ONNX Runtime's CPU Conv on (B, C, N) with C = 32..96 and N <= 32 runs one tiny im2col
GEMM per sample, and GroupNorm exports as reshape + InstanceNormalization. Here every
convolution (plain, strided, transposed) is the concatenation of a few shifted copies of
the (B, N, C) sequence and one MatMul over all B * N rows, and GroupNorm reduces over the
horizon and averages channels within a group with a constant matrix. The modules are
built from the trained ones and compute the same function (tests/export checks each one).
"""

import torch
from torch import nn


def taps(x: torch.Tensor, offsets: range) -> torch.Tensor:
    """x[:, t + o] for o in offsets side by side, zero outside the sequence (im2col).

    x (B, L, C) -> (B, L, len(offsets) * C); offsets must contain 0. One Gather of the
    zero-padded sequence: slices + concat cost ONNX Runtime three times the copying.
    """
    lo, hi = -offsets[0], offsets[-1]
    if lo == hi == 0:
        return x
    padded = nn.functional.pad(x, (0, 0, lo, hi))  # (B, lo + L + hi, C)
    index = torch.arange(x.shape[1])[:, None] + torch.arange(len(offsets))  # (L, taps) into padded
    return padded[:, index].flatten(2)


def _tap_range(kernel: int, padding: int, stride: int) -> range:
    """Offsets, in groups of `stride` steps, that kernel taps k = 0..kernel-1 reach (with 0)."""
    return range(min(0, (-padding) // stride), max(0, (kernel - 1 - padding) // stride) + 1)


def _check_plain(conv: nn.Module) -> None:
    if conv.dilation != (1,) or conv.groups != 1 or conv.padding_mode != "zeros":
        raise ValueError(f"{conv} has dilation, groups or padding mode that FastConv1d does not cover")


class FastConv1d(nn.Module):
    """nn.Conv1d (any stride s with output length L / s) on (B, L, C_in) -> (B, L / s, C_out).

    A stride-s conv is a stride-1 conv over the sequence of s-step groups (B, L / s, s * C_in):
    tap k reads x[s * t - p + k] = group t + (k - p) // s, slot (k - p) % s.
    """

    def __init__(self, conv: nn.Conv1d):
        super().__init__()
        _check_plain(conv)
        c_out, c_in, kernel = conv.weight.shape
        (self.stride,), (padding,) = conv.stride, conv.padding
        if not 2 * padding < kernel <= 2 * padding + self.stride:
            raise ValueError(f"{conv} does not map length L to L / stride")
        self.offsets = _tap_range(kernel, padding, self.stride)
        weight = torch.zeros(len(self.offsets), self.stride, c_in, c_out)
        for k in range(kernel):
            group, slot = divmod(k - padding, self.stride)
            weight[group - self.offsets[0], slot] = conv.weight.detach()[:, :, k].T
        self.register_buffer("weight", weight.reshape(-1, c_out))  # (taps * s * C_in, C_out)
        bias = conv.bias.detach() if conv.bias is not None else torch.zeros(c_out)
        self.register_buffer("bias", bias.clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.stride > 1:
            x = x.reshape(x.shape[0], -1, self.stride * x.shape[-1])  # (B, L / s, s * C_in)
        return taps(x, self.offsets) @ self.weight + self.bias


class FastConvTranspose1d(nn.Module):
    """nn.ConvTranspose1d with output length s * L on (B, L, C_in) -> (B, s * L, C_out).

    Output step s * t + r gets W_k^T x[t - (k - p) // s] for every tap k with (k - p) % s = r,
    so one MatMul of the shifted inputs yields all s phases of step t side by side.
    """

    def __init__(self, conv: nn.ConvTranspose1d):
        super().__init__()
        _check_plain(conv)
        c_in, c_out, kernel = conv.weight.shape
        (self.stride,), (padding,), (extra,) = conv.stride, conv.padding, conv.output_padding
        if kernel - 2 * padding + extra != self.stride:
            raise ValueError(f"{conv} does not map length L to stride * L")
        shifts = [-((k - padding) // self.stride) for k in range(kernel)]
        self.offsets = range(min(0, *shifts), max(0, *shifts) + 1)
        weight = torch.zeros(len(self.offsets), c_in, self.stride, c_out)
        for k, shift in enumerate(shifts):
            weight[shift - self.offsets[0], :, (k - padding) % self.stride] += conv.weight.detach()[:, :, k]
        self.register_buffer("weight", weight.reshape(-1, self.stride * c_out))  # (taps * C_in, s * C_out)
        self.register_buffer("bias", conv.bias.detach().repeat(self.stride))  # (s * C_out,)
        self.c_out = c_out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = taps(x, self.offsets) @ self.weight + self.bias  # (B, L, s * C_out)
        return y.reshape(y.shape[0], -1, self.c_out)


class FastGroupNorm(nn.Module):
    """nn.GroupNorm on (B, L, C): statistics over L and the channels of each group."""

    def __init__(self, norm: nn.GroupNorm):
        super().__init__()
        channels, groups = norm.num_channels, norm.num_groups
        group = torch.arange(channels) // (channels // groups)
        same = (group[:, None] == group[None, :]).float()
        self.register_buffer("average", same / same.sum(0))  # (C, C): mean over the group, per channel
        weight = norm.weight.detach() if norm.affine else torch.ones(channels)
        bias = norm.bias.detach() if norm.affine else torch.zeros(channels)
        self.register_buffer("weight", weight.clone())
        self.register_buffer("bias", bias.clone())
        self.eps = norm.eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean = x.mean(dim=1, keepdim=True) @ self.average  # (B, 1, C)
        centered = x - mean
        var = centered.square().mean(dim=1, keepdim=True) @ self.average  # (B, 1, C)
        return centered * (torch.rsqrt(var + self.eps) * self.weight) + self.bias


class FastResidualBlock1d(nn.Module):
    """ResidualBlock1d on (B, L, C_in) -> (B, L, C_out), FiLM by cond (B, cond_dim)."""

    def __init__(self, block):
        super().__init__()
        self.conv1, self.conv2 = FastConv1d(block.conv1), FastConv1d(block.conv2)
        self.norm1, self.norm2 = FastGroupNorm(block.norm1), FastGroupNorm(block.norm2)
        self.film = block.film
        self.skip = FastConv1d(block.skip) if isinstance(block.skip, nn.Conv1d) else nn.Identity()

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(cond).unsqueeze(1).chunk(2, dim=-1)  # (B, 1, C_out) each
        y = nn.functional.silu(self.norm1(self.conv1(h)))
        y = y * (1.0 + scale) + shift
        y = nn.functional.silu(self.norm2(self.conv2(y)))
        return y + self.skip(h)


class FastUnet1D(nn.Module):
    """ConditionalUnet1D with its interface: (B, C_in, N), cond -> (B, C_out, N).

    The transposes at both ends cancel against the caller's (JointNet works in (B, N, C)).
    """

    def __init__(self, unet):
        super().__init__()
        self.inp, self.out = FastConv1d(unet.inp), FastConv1d(unet.out)
        self.down_blocks = nn.ModuleList(FastResidualBlock1d(b) for b in unet.down_blocks)
        self.downsample = nn.ModuleList(FastConv1d(c) for c in unet.downsample)
        self.mid = FastResidualBlock1d(unet.mid)
        self.upsample = nn.ModuleList(FastConvTranspose1d(c) for c in unet.upsample)
        self.up_blocks = nn.ModuleList(FastResidualBlock1d(b) for b in unet.up_blocks)

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.inp(h.transpose(1, 2))  # (B, N, C0)
        skips = []
        for block, down in zip(self.down_blocks, self.downsample, strict=True):
            h = block(h, cond)
            skips.append(h)
            h = down(h)  # halves N
        h = self.mid(h, cond)  # (B, N/8, C3)
        for i in reversed(range(len(self.up_blocks))):
            h = self.upsample[i](h)  # doubles N
            h = self.up_blocks[i](torch.cat([h, skips[i]], dim=-1), cond)
        return self.out(h).transpose(1, 2)  # (B, C_out, N)
