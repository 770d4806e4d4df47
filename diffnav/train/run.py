"""Assembles a training run from the CLI's options: device, DDP, model, data, evaluation, resume."""

import os
import platform
import sys
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from diffnav.diffusion import EDMSchedule
from diffnav.nn import build_model, config_from_dict
from diffnav.nn.loss import EDMLoss
from diffnav.train.checkpoint import load_run
from diffnav.train.data import JointStream, LocalizerStream, localization_scenes
from diffnav.train.evaluate import JointEvaluator, LocalizerEvaluator
from diffnav.train.loop import TrainConfig, Trainer, count_macs, param_count, seed_everything

SAMPLER_DEFAULTS = {"localizer": 10, "joint": 15}  # denoising steps of the held-out evaluation (Heun)
HELD_OUT_SEED_OFFSET = 1_000_003  # held-out localizer scenes: a seed no training stream uses


def resolve_device(name: str) -> torch.device:
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise ValueError("--device cuda but no CUDA device is available")
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


@contextmanager
def process_group(device: torch.device):
    """In the torchrun process group while inside, when launched with WORLD_SIZE > 1; left on the
    way out. A rank that exits still holding it may abort at interpreter exit (gloo's worker
    threads torn down with the interpreter: "terminate called without an active exception",
    pytorch/pytorch#190489; seen once in CI as rank 1 finished while rank 0 ran the final
    evaluation), and torchrun then fails the whole run."""
    joined = int(os.environ.get("WORLD_SIZE", "1")) > 1 and not torch.distributed.is_initialized()
    if joined:
        if device.type == "cuda":
            torch.cuda.set_device(device)
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        yield
    finally:
        if joined:
            torch.distributed.destroy_process_group()


def load_scenes(paths: list[Path] | None) -> dict:
    """One dataset directory, or several pooled (a joint model trained on several world families)."""
    from diffnav.sim.dataset import concatenate, load_dataset

    if not paths:
        raise ValueError(
            "the joint model trains on stored scenes: pass --data DIR (from `diffnav data generate`)"
        )
    for path in paths:
        if not Path(path).is_dir():
            raise FileNotFoundError(
                f"dataset directory {path} not found (make one with `diffnav data generate`)"
            )
    return concatenate([load_dataset(path) for path in paths])


def launch(
    kind,
    out,
    data,
    resume,
    minutes,
    seed,
    device,
    threads,
    eval_data,
    init_localizer,
    maps,
    per_map,
    eval_every,
    eval_scenes,
    lr=5e-4,
    freeze_localizer=False,
    progress=True,
    distill_from=None,
    depth=0,
    worlds="circles",
) -> dict:
    """Build everything and train; returns the final held-out figures.

    distill_from: a localizer run to distil (fresh runs start from its first `depth` residual
    blocks, 0 = all of them; resumed runs reload it, as recorded in the checkpoint if not given).
    worlds: the localizer's training world family (circles | rects | both | floor); each launch
    records its own, so a resumed run may widen it. Held-out scenes stay circles for every launch.
    """
    data = [data] if isinstance(data, str | Path) else data  # one directory or several
    if threads:
        torch.set_num_threads(threads)
    device = resolve_device(device)
    with process_group(device):
        rank = int(os.environ.get("RANK", "0"))
        run_dir = Path(out)
        ckpt_path = run_dir / "checkpoint.pt"
        state = None
        if ckpt_path.exists():
            if not resume:
                raise FileExistsError(f"{run_dir} already holds a run: pass --resume or choose another --out")
            state = torch.load(ckpt_path, map_location="cpu", weights_only=False)
            if state["kind"] != kind:
                raise ValueError(f"{run_dir} holds a {state['kind']} run, not {kind}")
        seed_everything(seed)
        if kind != "localizer" and worlds != "circles":
            raise ValueError("--worlds applies to the localizer only (the joint model trains on --data)")
        if kind != "joint" and (init_localizer is not None or freeze_localizer):
            raise ValueError("--init-localizer and --freeze-localizer apply to the joint model only")
        if state is not None and distill_from is None:
            distill_from = state["info"].get("distill_from")
        teacher = None
        if distill_from is not None or depth:
            if kind != "localizer" or distill_from is None:
                raise ValueError(
                    "--depth needs --distill-from, and distillation applies to the localizer only"
                )
            teacher, _ = load_run(distill_from)
        if state is not None:
            model = build_model(kind, config_from_dict(kind, state["config"]))
        elif teacher is not None:
            model = build_model(kind, replace(teacher.config, depth=depth or teacher.config.depth))
            model.init_from_teacher(teacher)
        else:
            model = build_model(kind)
        schedule = EDMSchedule()
        rng = np.random.default_rng([seed, rank])
        if kind == "localizer":
            stream = LocalizerStream(worlds, maps, per_map, rng)
            held_out = localization_scenes(
                "circles", eval_scenes, np.random.default_rng(seed + HELD_OUT_SEED_OFFSET)
            )
            evaluate = LocalizerEvaluator(
                held_out, steps=SAMPLER_DEFAULTS[kind], schedule=schedule, device=device
            )
            data_info = {
                "train": f"on-the-fly {worlds} worlds (this launch; see runs)",
                "held_out": f"{eval_scenes} circles scenes, seed {seed + HELD_OUT_SEED_OFFSET}",
            }
        else:
            scenes = load_scenes(data)
            if eval_data is not None:
                held_out = {k: v[:eval_scenes] for k, v in load_scenes([eval_data]).items()}
            else:
                held_out = {k: v[-eval_scenes:] for k, v in scenes.items()}
                scenes = {k: v[:-eval_scenes] for k, v in scenes.items()}
            stream = JointStream(scenes, maps, per_map, rng)
            evaluate = JointEvaluator(
                held_out, steps=SAMPLER_DEFAULTS[kind], schedule=schedule, device=device
            )
            data_info = {
                "train": ", ".join(str(d) for d in data),
                "train_scenes": len(scenes["occupancy"]),
                "held_out": str(eval_data) if eval_data else "the last scenes of the training data",
                "held_out_scenes": len(held_out["occupancy"]),
            }
        tcfg = TrainConfig(
            maps=maps, per_map=per_map, lr=lr, eval_every_min=eval_every, freeze_localizer=freeze_localizer
        )
        launch_info = {
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "minutes": minutes,
            "device": str(device),
            "threads": torch.get_num_threads(),
            "world_size": int(os.environ.get("WORLD_SIZE", "1")),
            "worlds": worlds if kind == "localizer" else None,
            "command": " ".join(
                ["diffnav", *(["train"] if sys.argv[1:2] != ["train"] else []), *sys.argv[1:]]
            ),
        }
        info = {
            "kind": kind,
            "seed": seed,
            "config": model.config.to_dict(),
            "train": tcfg.to_dict(),
            "data": data_info,
            "params": param_count(model),
            "macs": count_macs(
                model, {"1": 1, "64": 64, "512": 512} if kind == "localizer" else {"1": 1, "64": 64}
            ),
            "sampler": {
                "sigma_min": schedule.sigma_min,
                "sigma_max": schedule.sigma_max,
                "rho": schedule.rho,
                "sigma_data": schedule.sigma_data,
                "steps": SAMPLER_DEFAULTS[kind],
                "heun": True,
            },
            "hardware": {
                "machine": platform.machine(),
                "processor": platform.processor(),
                "cpus": os.cpu_count(),
                "torch": torch.__version__,
            },
            "init_localizer": str(init_localizer) if init_localizer else None,
            "distill_from": str(distill_from) if distill_from else None,
            "runs": [launch_info | {"init_localizer": str(init_localizer) if init_localizer else None}],
        }
        loss = EDMLoss(P_mean=schedule.P_mean, P_std=schedule.P_std, sigma_data=model.config.sigma_data)
        trainer = Trainer(model, stream, evaluate, run_dir, tcfg, loss, device, info, teacher=teacher)
        if state is not None:
            trainer.load_state_dict(state)
        # Fresh or resumed: encoder H and the branch (and their EMA) from the run.
        if init_localizer is not None:
            localizer, _ = load_run(init_localizer)
            trainer.model.init_from_localizer(localizer)
            trainer.ema.init_from_localizer(localizer.to(device))
        return trainer.fit(minutes, progress=progress)
