"""Rank processes for tests/train/test_distributed.py, in a module of their own so that the
processes torch.multiprocessing spawns can import them (test modules load by file path)."""

import os
from pathlib import Path

import numpy as np
import torch

from diffnav.nn import LocalizerConfig, build_model
from diffnav.nn.loss import EDMLoss
from diffnav.train.data import LocalizerStream
from diffnav.train.loop import TrainConfig, Trainer
from diffnav.train.run import process_group

TINY = LocalizerConfig(
    enc_width=8, enc_dilations=(1,), loc_channels=4, loc_size=16, width=32, depth=1, emb_dim=8
)
STEPS = 4


def train(rank: int, run_dir: Path) -> dict:
    """STEPS steps of the tiny localizer on rank `rank`'s own stream; the final weights."""
    torch.manual_seed(0)  # the same initial weights on every rank (DDP also broadcasts rank 0's)
    model = build_model("localizer", TINY)
    stream = LocalizerStream("circles", maps=2, poses_per_map=4, rng=np.random.default_rng([0, rank]))
    tcfg = TrainConfig(maps=2, per_map=4, lr=3e-3, warmup_steps=1)
    trainer = Trainer(model, stream, None, run_dir, tcfg, EDMLoss(), torch.device("cpu"), {"seed": 0})
    for _ in range(STEPS):
        trainer.train_step(stream.next())
    return {k: v.clone() for k, v in trainer.model.state_dict().items()}


def rank_main(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(
        RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )  # fmt: skip
    torch.set_num_threads(1)
    with process_group(torch.device("cpu")):
        torch.save(train(rank, Path(out)), Path(out) / f"rank{rank}.pt")
