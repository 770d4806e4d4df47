"""Export a model's encoder and denoiser to ONNX with dynamic batch axes (M maps, B samples).

torch 2.13 has two exporters; both give correct dynamic shapes on these models (checked
by the parity tests at several batch sizes with M != B) and equally fast ONNX Runtime
graphs, but the TorchScript-based one (dynamo=False) exports in ~2 s instead of ~10-25 s
per graph, so it is the one used. It drops inputs a graph does not read; the server
feeds only the inputs a session declares. The denoiser goes out as `fast_denoiser`: the
same function in a layout that ONNX Runtime's CPU kernels run several times faster.
"""

import warnings
from pathlib import Path

import torch
from diffnav_export.fast_graphs import fast_denoiser
from diffnav_export.graphs import example_inputs, tensor_specs

OPSET = 17  # grid_sample needs >= 16


def export_onnx(model, out_dir: Path, opset: int = OPSET) -> dict[str, str]:
    """Write encoder.onnx and denoiser.onnx; return graph key -> file name."""
    specs = tensor_specs(model)
    args = example_inputs(model, num_maps=2, batch=3, generator=torch.Generator().manual_seed(0))
    modules = {"encoder": model.encoder.eval(), "denoiser": fast_denoiser(model)}
    files = {}
    for key, module in modules.items():
        inputs = [t["name"] for t in specs[key]["inputs"]]
        outputs = [t["name"] for t in specs[key]["outputs"]]
        axes = {t["name"]: {0: t["shape"][0]} for t in specs[key]["inputs"] + specs[key]["outputs"]}
        files[key] = f"{key}.onnx"
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # the exporter's deprecation and tracer notices
            torch.onnx.export(
                module,
                args[key],
                str(Path(out_dir) / files[key]),
                input_names=inputs,
                output_names=outputs,
                dynamic_axes=axes,
                opset_version=opset,
                dynamo=False,
            )
    return files
