"""Run directories: an exact-resume checkpoint and a small EMA model file, both written atomically.

RUN_DIR/checkpoint.pt  model, EMA, optimizer, step, RNG states (resume)
RUN_DIR/model.pt       kind, config, EMA weights, info (what load_run, export and evaluation read)
RUN_DIR/info.json      the same info, human-readable (model card figures, sampler defaults)
"""

import json
import os
from pathlib import Path

import torch

from diffnav.nn import build_model, config_from_dict


def atomic_save(obj, path: Path) -> None:
    """torch.save to a temporary file, then rename: a crash never leaves a torn checkpoint."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def write_json(obj: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)


def save_model_file(run_dir: Path, model, ema_state: dict, info: dict) -> None:
    payload = {"kind": model.kind, "config": model.config.to_dict(), "model": ema_state, "info": info}
    atomic_save(payload, run_dir / "model.pt")
    write_json(info, run_dir / "info.json")


def load_run(run_dir) -> tuple[torch.nn.Module, dict]:
    """(model with the EMA weights, in eval mode on CPU, info) of a training run directory."""
    path = Path(run_dir) / "model.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: not a training run directory (or no checkpoint yet)")
    payload = torch.load(path, map_location="cpu", weights_only=False)
    model = build_model(payload["kind"], config_from_dict(payload["kind"], payload["config"]))
    model.load_state_dict(payload["model"])
    return model.eval(), payload["info"]
