"""The denoiser that goes into denoiser.onnx: the trained one with its slow parts rewritten for ONNX Runtime.

The training modules in diffnav.nn stay as they are (running jobs' checkpoints keep
loading); here a copy of the denoiser gets the channels-last U-Net, the atlas samplers of
diffnav_export.fast_sampling (ray endpoints in its localizer branch, pose positions for the
U-Net's local features), on the same weights, computing the same function.
"""

import copy

from diffnav_export.fast_sampling import PointFeatureSampler, RayFeatureSampler
from diffnav_export.fast_unet1d import FastUnet1D
from diffnav_export.graphs import feature_shapes, horizon


def fast_denoiser(model):
    """model.denoiser with RayFeatureSampler in its branch (and PointFeatureSampler and
    FastUnet1D for the joint model).

    Same inputs and outputs, same weights.
    """
    shapes = feature_shapes(model)  # (C, H, W) of loc_features (and plan_features)
    if any(height != width for _, height, width in shapes):
        raise ValueError(f"feature maps must be square, got {shapes}")
    denoiser = copy.deepcopy(model.denoiser).eval()
    net = denoiser.net
    net.branch.rays = RayFeatureSampler(shapes[0][1])
    if model.kind == "joint":
        net.points = PointFeatureSampler(shapes[1][1])
        net.unet = FastUnet1D(net.unet, horizon(model.kind))
    return denoiser
