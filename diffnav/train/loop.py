"""The training loop: EDM denoising on streamed batches, EMA, periodic evaluation, checkpoints.

Time-boxed (`minutes`) rather than step-boxed, because the budget is CPU hours; a resumed
run restores model, EMA, optimizer, step counters and every RNG, so it continues exactly.
Under torchrun (WORLD_SIZE > 1) the objective is wrapped in DDP; rank 0 logs, evaluates
and checkpoints, and the ranks agree each step on whether time is up.
"""

import copy
import csv
import json
import os
import random
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from diffnav.nn.loss import EDMLoss
from diffnav.nn.precond import pose_to_vector
from diffnav.train.checkpoint import atomic_save, save_model_file


@dataclass
class TrainConfig:
    """Optimization and bookkeeping of one run (model sizes live in the model's config)."""

    maps: int  # maps encoded per batch
    per_map: int  # noisy samples per encoded map (B = maps * per_map)
    lr: float = 5e-4  # Adam learning rate after warmup
    warmup_steps: int = 300  # linear learning-rate warmup
    ema_decay: float = 0.999  # EMA of the weights (used for evaluation and export)
    grad_clip: float = 1.0  # max global gradient norm
    log_every: int = 25  # steps per log.csv row
    eval_every_min: float = 10.0  # minutes of training between held-out evaluations
    ckpt_every_min: float = 3.0  # minutes between checkpoints
    freeze_localizer: bool = False  # joint: keep encoder H and the first-pose branch as initialized

    def to_dict(self) -> dict:
        return asdict(self)


class DenoisingObjective(nn.Module):
    """Encoder + preconditioned denoiser + EDM loss as one module (what DDP wraps)."""

    def __init__(self, model: nn.Module, loss: EDMLoss):
        super().__init__()
        self.model, self.loss = model, loss
        self.cond_names = [n for n in model.input_names[2:] if not n.endswith("_features")]

    def forward(self, batch: dict, sigma: torch.Tensor, noise: torch.Tensor):
        """Mean loss and the mean loss on the first pose (the localization part)."""
        features = self.model.encoder(batch["occupancy"])
        x = self.loss.add_noise(batch["x0"], sigma, noise)  # (B, N, 3)
        cond = [batch[n] for n in self.cond_names]
        denoised = self.model.denoiser.vector(x, sigma, *cond, *features)
        per_pose = self.loss.per_pose_to(denoised, self.target(batch, x, sigma, cond), sigma)  # (B, N)
        return per_pose.mean(), per_pose[:, 0].mean()

    def target(self, batch: dict, x: torch.Tensor, sigma: torch.Tensor, cond: list) -> torch.Tensor:
        """What D should output at the noisy poses x: the clean poses.  # (B, N, 4)"""
        return pose_to_vector(batch["x0"])


class DistillationObjective(DenoisingObjective):
    """The student's D against a frozen teacher's D at the same noisy poses and sigmas.

    The teacher's output is the posterior mean the student should learn, where the clean
    pose is one draw from that posterior: a lower-variance target, so a smaller student
    (fewer residual blocks, started from the teacher's first ones) recovers in minutes.
    """

    def __init__(self, model: nn.Module, teacher: nn.Module, loss: EDMLoss):
        super().__init__(model, loss)
        self.teacher = teacher.eval().requires_grad_(False)

    def target(self, batch: dict, x: torch.Tensor, sigma: torch.Tensor, cond: list) -> torch.Tensor:
        with torch.no_grad():
            features = self.teacher.encoder(batch["occupancy"])
            return self.teacher.denoiser.vector(x, sigma, *cond, *features)


class Trainer:
    """Owns the model, EMA, optimizer and run directory of one training run."""

    def __init__(
        self, model, stream, evaluate, run_dir, tcfg: TrainConfig, loss: EDMLoss, device, info, teacher=None
    ):
        self.model, self.stream, self.evaluate = model.to(device), stream, evaluate
        self.run_dir, self.tcfg, self.device, self.info = Path(run_dir), tcfg, device, info
        self.ema = copy.deepcopy(self.model).requires_grad_(False)
        self.loss = loss
        self.objective = (  # a teacher model: distil it instead of denoising to the clean poses
            DenoisingObjective(self.model, loss)
            if teacher is None
            else DistillationObjective(self.model, teacher.to(device), loss)
        )
        self.world_size = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        if self.world_size > 1:
            self.objective = nn.parallel.DistributedDataParallel(
                self.objective, device_ids=[device.index] if device.type == "cuda" else None
            )
        if tcfg.freeze_localizer:  # their gradients stay None, so Adam and clipping skip them
            for p in self.model.localizer_parameters():
                p.requires_grad_(False)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=tcfg.lr)
        self.generator = torch.Generator().manual_seed(int(info["seed"]) + 7919 * self.rank)
        self.step, self.samples, self.train_s = 0, 0, 0.0
        self.history: list[dict] = []

    # --- state -------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "kind": self.model.kind,
            "config": self.model.config.to_dict(),
            "model": self.model.state_dict(),
            "ema": self.ema.state_dict(),
            "optimizer": self.opt.state_dict(),
            "step": self.step,
            "samples": self.samples,
            "train_s": self.train_s,
            "history": self.history,
            "rng": {
                "stream": self.stream.rng.bit_generator.state,
                "torch": self.generator.get_state(),
                "python": random.getstate(),
            },
            "info": self.info,
        }

    def load_state_dict(self, state: dict) -> None:
        if state["kind"] != self.model.kind or state["config"] != self.model.config.to_dict():
            raise ValueError("the checkpoint's model kind/config differ from the requested run")
        self.model.load_state_dict(state["model"])
        self.ema.load_state_dict(state["ema"])
        self.opt.load_state_dict(state["optimizer"])
        self.step, self.samples, self.train_s = state["step"], state["samples"], state["train_s"]
        self.history = state["history"]
        if self.rank == 0:
            self.stream.rng.bit_generator.state = state["rng"]["stream"]
            self.generator.set_state(state["rng"]["torch"])
        else:  # only rank 0's RNGs are saved: the others restart theirs from (seed, rank, step)
            self.stream.rng = np.random.default_rng([int(self.info["seed"]), self.rank, self.step])
            self.generator.manual_seed(int(self.info["seed"]) + 7919 * self.rank + 104729 * self.step)
        random.setstate(state["rng"]["python"])
        self.info["runs"] = state["info"].get("runs", []) + self.info.get("runs", [])[-1:]

    def save(self) -> None:
        if self.rank != 0:
            return
        self.info.update(steps=self.step, samples=self.samples, train_hours=self.train_s / 3600.0)
        if self.history:
            self.info["evaluation"] = self.history[-1]
        atomic_save(self.state_dict(), self.run_dir / "checkpoint.pt")
        save_model_file(self.run_dir, self.model, self.ema.state_dict(), self.info)

    # --- one step ----------------------------------------------------------------------------
    def train_step(self, batch: dict) -> tuple[float, float]:
        batch = {k: torch.from_numpy(np.ascontiguousarray(v)).to(self.device) for k, v in batch.items()}
        sigma, noise = self.loss.sample_noise(batch["x0"].cpu(), self.generator)
        lr = self.tcfg.lr * min(1.0, (self.step + 1) / self.tcfg.warmup_steps)
        for group in self.opt.param_groups:
            group["lr"] = lr
        loss, loss_first = self.objective(batch, sigma.to(self.device), noise.to(self.device))
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.model.parameters(), self.tcfg.grad_clip)
        self.opt.step()
        decay = min(self.tcfg.ema_decay, (1.0 + self.step) / (10.0 + self.step))
        with torch.no_grad():
            ema_params, params = list(self.ema.parameters()), list(self.model.parameters())
            torch._foreach_lerp_(ema_params, params, 1.0 - decay)
        self.step += 1
        self.samples += int(batch["x0"].shape[0]) * self.world_size
        return loss.item(), loss_first.item()

    # --- the loop ----------------------------------------------------------------------------
    def run_evaluation(self) -> None:
        if self.rank != 0 or self.evaluate is None:
            return
        t0 = time.time()
        figures = self.evaluate(self.ema)
        figures.update(step=self.step, train_hours=self.train_s / 3600.0, eval_s=time.time() - t0)
        self.history.append(figures)
        with open(self.run_dir / "eval.jsonl", "a") as f:
            f.write(json.dumps(figures) + "\n")
        plot_curves(self.run_dir)

    def fit(self, minutes: float, progress: bool = True) -> dict:
        """Train for `minutes` of wall time (evaluation included), then evaluate and checkpoint."""
        from tqdm import tqdm

        self.run_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.run_dir / "log.csv"
        if self.rank == 0 and not log_path.exists():
            append_csv(log_path, ["step", "train_hours", "loss", "loss_first_pose", "lr", "samples_per_s"])
        t_end = time.time() + 60.0 * minutes
        next_eval = self.train_s + 60.0 * self.tcfg.eval_every_min
        next_ckpt = time.time() + 60.0 * self.tcfg.ckpt_every_min
        bar = tqdm(disable=not progress or self.rank != 0, desc=f"train {self.model.kind}", unit="step")
        window, window_t, window_samples = [], time.time(), 0
        while not self._time_up(t_end):
            t0 = time.time()
            loss, loss_first = self.train_step(self.stream.next())
            self.train_s += time.time() - t0
            window.append((loss, loss_first))
            window_samples += self.tcfg.maps * self.tcfg.per_map * self.world_size
            bar.update(1)
            if self.step % self.tcfg.log_every == 0:
                mean = np.mean(window, axis=0)
                rate = window_samples / max(time.time() - window_t, 1e-9)
                bar.set_postfix(loss=f"{mean[0]:.4f}", first=f"{mean[1]:.4f}", rate=f"{rate:.0f}/s")
                if self.rank == 0:
                    lr = self.opt.param_groups[0]["lr"]
                    row = [
                        self.step,
                        f"{self.train_s / 3600:.5f}",
                        f"{mean[0]:.6f}",
                        f"{mean[1]:.6f}",
                        f"{lr:.3g}",
                    ]
                    append_csv(log_path, [*row, f"{rate:.1f}"])
                self.info["samples_per_s"] = rate
                window, window_t, window_samples = [], time.time(), 0
            if self.train_s >= next_eval:
                self.run_evaluation()
                next_eval = self.train_s + 60.0 * self.tcfg.eval_every_min
                next_ckpt = 0.0
            if time.time() >= next_ckpt:
                self.save()
                next_ckpt = time.time() + 60.0 * self.tcfg.ckpt_every_min
        bar.close()
        self.run_evaluation()
        self.save()
        return self.history[-1] if self.history else {}

    def _time_up(self, t_end: float) -> bool:
        up = time.time() >= t_end
        if self.world_size > 1:  # every rank stops at the same step
            flag = torch.tensor([float(up)], device=self.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            up = bool(flag.item())
        return up


def append_csv(path: Path, row: list) -> None:
    with open(path, "a", newline="") as f:
        csv.writer(f).writerow(row)


def plot_curves(run_dir: Path) -> None:
    """curve.png: training loss and held-out success against training hours."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(run_dir / "log.csv") as f:
        rows = list(csv.DictReader(f))
    evals = []
    if (run_dir / "eval.jsonl").exists():
        with open(run_dir / "eval.jsonl") as f:
            evals = [json.loads(line) for line in f]
    fig, (ax_loss, ax_success) = plt.subplots(1, 2, figsize=(10, 4))
    if rows:
        hours = [float(r["train_hours"]) for r in rows]
        ax_loss.plot(hours, [float(r["loss"]) for r in rows], label="loss")
        if any(r["loss_first_pose"] != r["loss"] for r in rows):  # the joint model: localization part
            ax_loss.plot(
                hours, [float(r["loss_first_pose"]) for r in rows], label="loss, first pose", alpha=0.7
            )
        ax_loss.set_yscale("log")
    ax_loss.set(xlabel="training hours", ylabel="EDM loss", title="training loss")
    ax_loss.legend()
    keys = [k for k in (evals[-1] if evals else {}) if k.startswith("success") or k.startswith("loc_")]
    for key in keys:  # evaluations of earlier code may lack a figure added since
        points = [(e["train_hours"], e[key]) for e in evals if key in e]
        ax_success.plot(*zip(*points, strict=True), marker="o", label=key)
    ax_success.set(xlabel="training hours", ylabel="rate", ylim=(0, 1), title="held-out success")
    if keys:
        ax_success.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(run_dir / "curve.png", dpi=100)
    plt.close(fig)


def count_macs(model, batch_sizes: dict[str, int]) -> dict:
    """MACs of one encoder call per map and of one denoiser call at the serving batch sizes."""
    from torch.utils.flop_counter import FlopCounterMode

    horizon = 1 if model.kind == "localizer" else 32
    out = {}
    with torch.no_grad():
        occ = torch.zeros(1, 1, 64, 64)
        counter = FlopCounterMode(display=False)
        with counter:
            features = model.encoder(occ)
        out["encoder_per_map"] = counter.get_total_flops() // 2
        for name, size in batch_sizes.items():
            inputs = {
                "x": torch.zeros(size, horizon, 3),
                "sigma": torch.ones(size),
                "scan": torch.ones(size, 64),
                "goal": torch.zeros(size, 3),
                "map_index": torch.zeros(size, dtype=torch.long),
            }
            args = [inputs[n] for n in model.input_names if not n.endswith("_features")] + list(features)
            counter = FlopCounterMode(display=False)
            with counter:
                model.denoiser(*args)
            out[f"denoiser_{name}"] = counter.get_total_flops() // 2
    return out


def param_count(model) -> dict:
    return {
        "total": sum(p.numel() for p in model.parameters()),
        "encoder": sum(p.numel() for p in model.encoder.parameters()),
        "denoiser": sum(p.numel() for p in model.denoiser.parameters()),
    }


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
