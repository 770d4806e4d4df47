"""The 1D U-Net of diffnav.nn.unet1d in channels-last layout, for the exported graph only.

ONNX Runtime's CPU Conv on (B, C, N) with C = 32..96 and N <= 32 runs one tiny im2col
GEMM per sample, and GroupNorm exports as reshape + InstanceNormalization. Here every
convolution (plain, strided, transposed) is the concatenation of a few shifted copies of
the (B, N, C) sequence and one Gemm (bias included) over all B * N rows, and GroupNorm is
one InstanceNormalization over each group's (channels x horizon) between two transposes.
Each module knows the length of the sequence it gets (the horizon is fixed per bundle),
so the exported graph has constant indices and shapes: only the batch axis is dynamic,
and no Shape/Range arithmetic runs per call (a third of the graph's nodes before). The
blocks' FiLM layers run as one Gemm (they all read the same conditioning vector). A replan's
1-row call runs ~500 kernels of about a microsecond each (695 before these two): nodes count.
The modules are built from the trained ones and compute the same function (tests/export
checks each one).
"""

import torch
from torch import nn


class Taps(nn.Module):
    """x[:, stride * t + o] for o in offsets side by side, zero outside the sequence (im2col), as rows.

    x (B, L, C) -> (B * L_out, len(offsets) * C) with L_out = ceil(L / stride). One Gather of the
    zero-padded sequence: slices + concat cost ONNX Runtime three times the copying.
    """

    def __init__(self, offsets: range, length: int, channels: int, stride: int = 1):
        super().__init__()
        steps = torch.arange(0, length, stride)  # (L_out,) the taps' anchor positions
        index = steps[:, None] + torch.tensor(list(offsets))  # (L_out, taps), may reach outside [0, L)
        self.pad = (max(0, -int(index.min())), max(0, int(index.max()) - (length - 1)))
        self.register_buffer("index", index + self.pad[0], persistent=False)  # into the padded x
        self.plain = self.pad == (0, 0) and index.shape[1] == 1 and stride == 1  # x itself, as rows
        self.width = len(offsets) * channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.plain:
            x = nn.functional.pad(x, (0, 0, *self.pad))[:, self.index]  # (B, L_out, taps, C)
        return x.reshape(-1, self.width)


def _check_plain(conv: nn.Module) -> None:
    if conv.dilation != (1,) or conv.groups != 1 or conv.padding_mode != "zeros":
        raise ValueError(f"{conv} has dilation, groups or padding mode that FastConv1d does not cover")


class FastConv1d(nn.Module):
    """nn.Conv1d (any stride s with output length L / s) on (B, L, C_in) -> (B, L / s, C_out).

    Output step t reads x[s * t - p + k] for the kernel's taps k: a Gather of exactly those
    rows (a stride-2 conv multiplies no zero taps) and one Gemm with the bias inside.
    """

    def __init__(self, conv: nn.Conv1d, length: int):
        super().__init__()
        _check_plain(conv)
        c_out, c_in, kernel = conv.weight.shape
        (stride,), (padding,) = conv.stride, conv.padding
        if not 2 * padding < kernel <= 2 * padding + stride:
            raise ValueError(f"{conv} does not map length L to L / stride")
        if length % stride:
            raise ValueError(f"{conv} needs a length divisible by {stride}, got {length}")
        self.shape = (length, c_in, length // stride, c_out)  # L_in, C_in, L_out, C_out
        self.taps = Taps(range(-padding, kernel - padding), length, c_in, stride=stride)
        weight = conv.weight.detach().permute(2, 1, 0).reshape(kernel * c_in, c_out)  # [k, c_in] rows
        self.register_buffer("weight", weight.contiguous())  # (kernel * C_in, C_out)
        bias = conv.bias.detach() if conv.bias is not None else torch.zeros(c_out)
        self.register_buffer("bias", bias.clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        *_, length_out, c_out = self.shape
        rows = self.taps(x)  # (B * L_out, kernel * C_in)
        return torch.addmm(self.bias, rows, self.weight).reshape(-1, length_out, c_out)


class FastConvTranspose1d(nn.Module):
    """nn.ConvTranspose1d with output length s * L on (B, L, C_in) -> (B, s * L, C_out).

    Output step s * t + r gets W_k^T x[t - (k - p) // s] for every tap k with (k - p) % s = r,
    so one MatMul of the shifted inputs yields all s phases of step t side by side.
    """

    def __init__(self, conv: nn.ConvTranspose1d, length: int):
        super().__init__()
        _check_plain(conv)
        c_in, c_out, kernel = conv.weight.shape
        (self.stride,), (padding,), (extra,) = conv.stride, conv.padding, conv.output_padding
        if kernel - 2 * padding + extra != self.stride:
            raise ValueError(f"{conv} does not map length L to stride * L")
        shifts = [-((k - padding) // self.stride) for k in range(kernel)]
        offsets = range(min(0, *shifts), max(0, *shifts) + 1)
        self.taps = Taps(offsets, length, c_in)
        weight = torch.zeros(len(offsets), c_in, self.stride, c_out)
        for k, shift in enumerate(shifts):
            weight[shift - offsets[0], :, (k - padding) % self.stride] += conv.weight.detach()[:, :, k]
        self.register_buffer("weight", weight.reshape(-1, self.stride * c_out))  # (taps * C_in, s * C_out)
        self.register_buffer("bias", conv.bias.detach().repeat(self.stride))  # (s * C_out,)
        self.shape = (self.stride * length, c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.addmm(self.bias, self.taps(x), self.weight)  # (B * L, s * C_out)
        return y.reshape(-1, *self.shape)


class FastGroupNorm(nn.Module):
    """nn.GroupNorm on (B, L, C) for one length L: statistics over L and the channels of each group.

    (B, L, C) -> (B, C, L) -> (B, G, C / G * L), whose rows are the groups: one
    InstanceNormalization, then the affine per channel (7 nodes; mean and mean-square through
    reduces and a group-averaging MatMul took 15).
    """

    def __init__(self, norm: nn.GroupNorm, length: int):
        super().__init__()
        self.shape = (norm.num_groups, length, norm.num_channels)  # G, L, C
        weight = norm.weight.detach() if norm.affine else torch.ones(norm.num_channels)
        bias = norm.bias.detach() if norm.affine else torch.zeros(norm.num_channels)
        self.register_buffer("weight", weight.clone())
        self.register_buffer("bias", bias.clone())
        self.register_buffer("unit", torch.ones(norm.num_groups))  # the groups' own affine: none
        self.register_buffer("zero", torch.zeros(norm.num_groups))
        self.eps = norm.eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        groups, length, channels = self.shape
        rows = x.transpose(1, 2).reshape(-1, groups, channels // groups * length)  # (B, G, C / G * L)
        y = nn.functional.instance_norm(rows, weight=self.unit, bias=self.zero, eps=self.eps)
        y = y.reshape(-1, channels, length)
        return y.transpose(1, 2) * self.weight + self.bias  # (B, L, C)


class FastResidualBlock1d(nn.Module):
    """ResidualBlock1d on (B, L, C_in) -> (B, L, C_out), FiLM by its part of the U-Net's one FiLM Gemm."""

    def __init__(self, block, length: int):
        super().__init__()
        self.conv1, self.conv2 = FastConv1d(block.conv1, length), FastConv1d(block.conv2, length)
        self.norm1, self.norm2 = FastGroupNorm(block.norm1, length), FastGroupNorm(block.norm2, length)
        self.skip = FastConv1d(block.skip, length) if isinstance(block.skip, nn.Conv1d) else nn.Identity()

    def forward(self, h: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        """scale (1 + the trained FiLM scale), shift: (B, 1, C_out)."""
        y = nn.functional.silu(self.norm1(self.conv1(h)))
        y = y * scale + shift
        y = nn.functional.silu(self.norm2(self.conv2(y)))
        return y + self.skip(h)


def joined_film(blocks) -> tuple[nn.Linear, list[int]]:
    """The blocks' FiLM layers as one Linear (their outputs side by side, each scale + 1 folded
    into its bias), and each block's output width."""
    films = [b.film for b in blocks]
    joined = nn.Linear(films[0].in_features, sum(f.out_features for f in films))
    with torch.no_grad():
        joined.weight.copy_(torch.cat([f.weight for f in films]))
        bias = [f.bias.detach().clone() for f in films]
        for b in bias:
            b[: len(b) // 2] += 1.0  # FiLM's scale as 1 + scale
        joined.bias.copy_(torch.cat(bias))
    return joined, [f.out_features for f in films]


class FastUnet1D(nn.Module):
    """ConditionalUnet1D with its interface: (B, C_in, N), cond -> (B, C_out, N), for one horizon N.

    The transposes at both ends cancel against the caller's (JointNet works in (B, N, C)).
    """

    def __init__(self, unet, horizon: int):
        super().__init__()
        if horizon % 8:
            raise ValueError(f"the horizon must be divisible by 8, got {horizon}")
        lengths = [horizon >> i for i in range(3)]  # input lengths of the 3 stages: N, N/2, N/4
        self.inp, self.out = FastConv1d(unet.inp, horizon), FastConv1d(unet.out, horizon)
        self.down_blocks = nn.ModuleList(
            FastResidualBlock1d(b, n) for b, n in zip(unet.down_blocks, lengths, strict=True)
        )
        self.downsample = nn.ModuleList(
            FastConv1d(c, n) for c, n in zip(unet.downsample, lengths, strict=True)
        )
        self.mid = FastResidualBlock1d(unet.mid, horizon // 8)
        self.upsample = nn.ModuleList(
            FastConvTranspose1d(c, n // 2) for c, n in zip(unet.upsample, lengths, strict=True)
        )
        self.up_blocks = nn.ModuleList(
            FastResidualBlock1d(b, n) for b, n in zip(unet.up_blocks, lengths, strict=True)
        )
        # FiLM of down_blocks, mid, up_blocks (the order forward uses them in), one Gemm.
        self.film, self.film_widths = joined_film([*unet.down_blocks, unet.mid, *unet.up_blocks])

    def forward(self, h: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        film = self.film(cond).unsqueeze(1)  # (B, 1, sum of 2 C_out)
        films, start = [], 0
        for width in self.film_widths:  # constant slices: (scale, shift) (B, 1, C_out) per block
            middle = start + width // 2
            films.append((film[..., start:middle], film[..., middle : start + width]))
            start += width
        h = self.inp(h.transpose(1, 2))  # (B, N, C0)
        skips = []
        for k, (block, down) in enumerate(zip(self.down_blocks, self.downsample, strict=True)):
            h = block(h, *films[k])
            skips.append(h)
            h = down(h)  # halves N
        h = self.mid(h, *films[len(self.down_blocks)])  # (B, N/8, C3)
        for i in reversed(range(len(self.up_blocks))):
            h = self.upsample[i](h)  # doubles N
            h = self.up_blocks[i](torch.cat([h, skips[i]], dim=-1), *films[-len(self.up_blocks) + i])
        return self.out(h).transpose(1, 2)  # (B, C_out, N)
