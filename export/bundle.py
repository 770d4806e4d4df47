"""Write a model bundle: both graphs as ONNX and TorchScript, the model card and manifest.json.

The bundle is built in a temporary directory beside the target and renamed into place,
so a reader (the registry of a running server) never sees a half-written bundle.
"""

import datetime
import os
import shutil
import tempfile
from pathlib import Path

from diffnav_export.graphs import horizon, parameter_counts, tensor_specs
from diffnav_export.manifest import GraphSpec, Manifest, SamplerDefaults, Schedule, TensorSpec, write_manifest
from diffnav_export.onnx_export import export_onnx
from diffnav_export.torchscript_export import export_torchscript

from diffnav.constants import MAP_SIZE, NUM_RAYS
from diffnav.diffusion.edm import EDMSchedule

# Sampler defaults when the run does not record them: the contract's steps, Euler steps
# (one denoiser call per step, what the speed targets count), and a warm-start noise of
# 0.05 (1.6 pixels): enough to correct a path to a new scan, small enough to keep its mode.
DEFAULT_SAMPLER = {
    "localize_steps": 10,
    "plan_steps": 5,
    "replan_steps": 1,
    "replan_sigma": 0.05,
    "heun": False,
    "lower_order_final": False,
    "stop_at_sigma_min": False,
    "churn": 0.0,
    "churn_sigma_min": 0.0,
    "sde_eta": 0.0,
    "stochastic_min_steps": 1,
}


def _schedule(model, info: dict) -> Schedule:
    """The run's sigma schedule (info may keep it at the top level or under "sampler")."""
    recorded = info | info.get("sampler", {})
    base = EDMSchedule(sigma_data=getattr(model.config, "sigma_data", EDMSchedule.sigma_data))
    return Schedule(
        sigma_min=float(recorded.get("sigma_min", base.sigma_min)),
        sigma_max=float(recorded.get("sigma_max", base.sigma_max)),
        sigma_data=float(recorded.get("sigma_data", base.sigma_data)),
        rho=float(recorded.get("rho", base.rho)),
    )


def _tensor_specs(specs: list[dict]) -> tuple[TensorSpec, ...]:
    return tuple(TensorSpec(t["name"], tuple(t["shape"]), t["dtype"]) for t in specs)


def _sampler(info: dict) -> SamplerDefaults:
    recorded = info.get("sampler", {})
    values = {k: type(v)(recorded.get(k, v)) for k, v in DEFAULT_SAMPLER.items()}
    return SamplerDefaults(**values)


def export_bundle(
    model,
    info: dict,
    out: Path,
    name: str | None = None,
    version: str | None = None,
    default: bool = False,
    model_card: Path | None = None,
) -> Manifest:
    """Export `model` (a diffnav.nn model, as load_run returns it) to the bundle directory `out`."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    specs = tensor_specs(model)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        onnx_files = export_onnx(model, tmp)
        ts_files = export_torchscript(model, tmp)
        if model_card is not None and Path(model_card).is_file():
            shutil.copyfile(model_card, tmp / "MODEL.md")
        manifest = Manifest(
            name=name or out.name,
            version=str(version or info.get("version", "1")),
            kind=model.kind,
            map_size=MAP_SIZE,
            num_rays=NUM_RAYS,
            horizon=horizon(model.kind),
            schedule=_schedule(model, info),
            sampler=_sampler(info),
            graphs={
                key: GraphSpec(
                    onnx=onnx_files[key],
                    torchscript=ts_files[key],
                    inputs=_tensor_specs(spec["inputs"]),
                    outputs=_tensor_specs(spec["outputs"]),
                )
                for key, spec in specs.items()
            },
            parameters=parameter_counts(model),
            default=default,
            created=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        )
        write_manifest(tmp, manifest)
        os.chmod(tmp, 0o755)
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, old / out.name)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest
