"""Export a model's encoder and denoiser as TorchScript (traced: the graphs have no data-dependent flow)."""

import warnings
from pathlib import Path

import torch
from diffnav_export.graphs import example_inputs


def export_torchscript(model, out_dir: Path) -> dict[str, str]:
    """Write encoder.pt and denoiser.pt; return graph key -> file name."""
    args = example_inputs(model, num_maps=2, batch=3, generator=torch.Generator().manual_seed(0))
    files = {}
    for key in ("encoder", "denoiser"):
        files[key] = f"{key}.pt"
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # tracer notices about python scalars
            traced = torch.jit.trace(getattr(model, key).eval(), args[key], check_trace=False)
        traced.save(str(Path(out_dir) / files[key]))
    return files
