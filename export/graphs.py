"""The two graphs of a bundle, as DESIGN.md's tables define them: names, shapes, example inputs.

Shared by the ONNX and TorchScript exporters and by the parity tests, so that every
exported file has the same signature.
"""

import torch

from diffnav.constants import HORIZON, MAP_SIZE, NUM_RAYS

FEATURE_NAMES = {"localizer": ("loc_features",), "joint": ("loc_features", "plan_features")}


def horizon(kind: str) -> int:
    """Poses per sample: one pose for the localizer, a path for the joint model."""
    return 1 if kind == "localizer" else HORIZON


def denoiser_input_names(kind: str) -> list[str]:
    goal = ["goal"] if kind == "joint" else []
    return ["x", "sigma", "scan", *goal, "map_index", *FEATURE_NAMES[kind]]


def feature_shapes(model) -> list[tuple[int, ...]]:
    """(C, H, W) of each encoder output."""
    with torch.no_grad():
        features = model.encoder(torch.zeros(1, 1, MAP_SIZE, MAP_SIZE))
    return [tuple(f.shape[1:]) for f in features]


def tensor_specs(model) -> dict[str, dict[str, list[dict]]]:
    """Input and output specs of both graphs (M = maps, B = samples are the dynamic axes)."""
    kind = model.kind
    features = [
        {"name": n, "shape": ["M", *s], "dtype": "float32"}
        for n, s in zip(FEATURE_NAMES[kind], feature_shapes(model), strict=True)
    ]
    rows = {
        "x": ["B", horizon(kind), 3],
        "sigma": ["B"],
        "scan": ["B", NUM_RAYS],
        "goal": ["B", 3],
        "map_index": ["B"],
    }
    by_name = {f["name"]: f for f in features}
    inputs = [
        by_name.get(n) or {"name": n, "shape": rows[n], "dtype": "int64" if n == "map_index" else "float32"}
        for n in denoiser_input_names(kind)
    ]
    return {
        "encoder": {
            "inputs": [{"name": "occupancy", "shape": ["M", 1, MAP_SIZE, MAP_SIZE], "dtype": "float32"}],
            "outputs": features,
        },
        "denoiser": {
            "inputs": inputs,
            "outputs": [{"name": "denoised", "shape": ["B", horizon(kind), 3], "dtype": "float32"}],
        },
    }


def example_inputs(model, num_maps: int, batch: int, generator: torch.Generator) -> dict[str, tuple]:
    """Random inputs of both graphs: a random raster, poses in the map, sigmas over the schedule."""
    kind = model.kind
    occupancy = (torch.rand(num_maps, 1, MAP_SIZE, MAP_SIZE, generator=generator) < 0.15).float()
    with torch.no_grad():
        features = tuple(model.encoder(occupancy))
    x = torch.rand(batch, horizon(kind), 3, generator=generator) * 2.0 - 1.0
    x[..., 2] *= torch.pi
    sigma = torch.exp(torch.rand(batch, generator=generator) * 8.0 - 6.0)  # 0.0025 .. 7.4
    scan = torch.rand(batch, NUM_RAYS, generator=generator) * 2.0
    scan[scan > 1.8] = 4.0  # some rays hit nothing
    goal = [torch.rand(batch, 3, generator=generator) * 2.0 - 1.0] if kind == "joint" else []
    map_index = torch.randint(0, num_maps, (batch,), generator=generator)
    return {"encoder": (occupancy,), "denoiser": (x, sigma, scan, *goal, map_index, *features)}


def parameter_counts(model) -> dict[str, int]:
    modules = {"encoder": model.encoder, "denoiser": model.denoiser}
    counts = {key: sum(p.numel() for p in m.parameters()) for key, m in modules.items()}
    return counts | {"total": counts["encoder"] + counts["denoiser"]}
