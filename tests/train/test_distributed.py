"""Data-parallel training as torchrun runs it, on CPU with gloo: the ranks stay in step.

DDP averages the ranks' gradients, so after any number of steps every rank holds the same
weights, and those differ from what either rank would have learned from its own data alone.
The second test launches `diffnav train` itself under torchrun with two processes.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import torch
import torch.multiprocessing as mp
from ddp_ranks import rank_main, train
from ports import free_ports


def test_ddp_ranks_hold_the_same_weights_and_learn_from_each_other(tmp_path, monkeypatch):
    mp.spawn(rank_main, args=(2, free_ports(1)[0], str(tmp_path)), nprocs=2, join=True)
    ranks = [torch.load(tmp_path / f"rank{r}.pt") for r in range(2)]
    for name in ranks[0]:
        torch.testing.assert_close(ranks[0][name], ranks[1][name], atol=0, rtol=0)
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    torch.set_num_threads(1)
    alone = train(0, tmp_path / "alone")  # rank 0's data without rank 1's gradients
    moved = max((ranks[0][k] - alone[k]).abs().max().item() for k in alone if alone[k].is_floating_point())
    assert moved > 1e-4


def test_diffnav_train_under_torchrun_counts_both_ranks(tmp_path):
    out, bin_dir = tmp_path / "run", Path(sys.executable).parent  # both scripts come with the install
    cmd = [
        str(bin_dir / "torchrun"), "--standalone", "--nproc_per_node", "2", str(bin_dir / "diffnav"),
        "train", "--model", "localizer", "--out", str(out),
        "--minutes", "0.05", "--maps", "2", "--per-map", "4", "--threads", "1", "--device", "cpu",
    ]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    info = json.loads((out / "info.json").read_text())
    assert info["runs"][-1]["world_size"] == 2
    assert info["steps"] > 0 and info["samples"] == info["steps"] * 2 * 4 * 2  # maps x per map x ranks
    assert "loc_2pct" in info["evaluation"]  # rank 0 evaluated and wrote the model file
