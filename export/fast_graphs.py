"""The denoiser that goes into denoiser.onnx: the trained one with its slow parts rewritten for ONNX Runtime.

The training modules in diffnav.nn stay as they are (running jobs' checkpoints keep
loading); here a copy of the denoiser gets the channels-last U-Net and, in its localizer
branch, the cheaper ray sampler, on the same weights, computing the same function.
"""

import copy

from diffnav_export.fast_localizer import RayFeatureSampler
from diffnav_export.fast_unet1d import FastUnet1D
from diffnav_export.graphs import feature_shapes


def fast_denoiser(model):
    """model.denoiser with RayFeatureSampler in its branch (and FastUnet1D for the joint model).

    Same inputs and outputs, same weights.
    """
    _, height, width = feature_shapes(model)[0]  # loc_features (C, H, W)
    if height != width:
        raise ValueError(f"loc_features must be square, got {height}x{width}")
    denoiser = copy.deepcopy(model.denoiser).eval()
    net = denoiser.net
    net.branch.rays = RayFeatureSampler(height)
    if model.kind == "joint":
        net.unet = FastUnet1D(net.unet)
    return denoiser
