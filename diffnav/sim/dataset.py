"""Scenario datasets on disk: deterministic, resumable shards (see docs/DESIGN.md, "Datasets").

Shard k is drawn from its own generator seeded by (seed, k), so the files do not depend on
how many workers made them or in what order; each file is written to a temporary name and
renamed, so an interrupted run leaves only whole shards and resumes at the first missing one.
The zip members carry a fixed timestamp, so the same seed gives byte-identical files.
"""

import io
import json
import math
import os
import zipfile
from collections import Counter
from multiprocessing import Pool
from pathlib import Path

import numpy as np

from diffnav.constants import HORIZON
from diffnav.sim.scenario import Scenario, sample_scenario
from diffnav.sim.worlds import KINDS

META = "meta.json"
MAX_ATTEMPTS_PER_SCENARIO = 50  # give up on a shard whose discard rate says the generator is broken
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed member timestamp: byte-identical shards


def shard_name(index: int) -> str:
    return f"shard_{index:05d}.npz"


def _pad(rows: list[np.ndarray], width: int) -> np.ndarray:
    """Stack variable-length (K_i, width) arrays into (S, K, width) float32, NaN-padded."""
    count = max((len(r) for r in rows), default=0)
    out = np.full((len(rows), count, width), np.nan, dtype=np.float32)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


def _shard_arrays(scenarios: list[Scenario]) -> dict[str, np.ndarray]:
    """The table of docs/DESIGN.md for one shard."""
    return {
        "occupancy": np.stack([s.occupancy for s in scenarios]).astype(np.uint8),
        "circles": _pad([s.world.circles for s in scenarios], 3),
        "rects": _pad([s.world.rects for s in scenarios], 5),
        "start": np.stack([s.start for s in scenarios]).astype(np.float32),
        "goal": np.stack([s.goal for s in scenarios]).astype(np.float32),
        "scan_clean": np.stack([s.scan_clean for s in scenarios]).astype(np.float32),
        "scan_noisy": np.stack([s.scan_noisy for s in scenarios]).astype(np.float32),
        "path": np.stack([s.path for s in scenarios]).astype(np.float32),
    }


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """np.savez_compressed, but deterministic (fixed timestamps) and atomic (temp file + rename)."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for key, value in arrays.items():
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.ascontiguousarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, buffer.getvalue())
    os.replace(tmp, path)


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def make_shard(kind: str, seed: int, index: int, size: int) -> tuple[list[Scenario], Counter, int]:
    """Scenarios of shard `index`: attempts from the shard's own generator until `size` are valid."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
    discards: Counter = Counter()
    scenarios, attempts = [], 0
    while len(scenarios) < size:
        if attempts >= MAX_ATTEMPTS_PER_SCENARIO * size:
            raise RuntimeError(f"shard {index}: {attempts} attempts gave only {len(scenarios)} ({discards})")
        attempts += 1
        scenario = sample_scenario(kind, rng, discards)
        if scenario is not None:
            scenarios.append(scenario)
    return scenarios, discards, attempts


def _shard_job(job: tuple) -> tuple[int, dict, int]:
    """Make and write one shard (runs in a worker process)."""
    kind, seed, index, size, out = job
    scenarios, discards, attempts = make_shard(kind, seed, index, size)
    write_npz(Path(out) / shard_name(index), _shard_arrays(scenarios))
    return index, dict(discards), attempts


def _shard_sizes(count: int, shard_size: int) -> list[int]:
    return [min(shard_size, count - k * shard_size) for k in range(math.ceil(count / shard_size))]


def generate(
    kind: str,
    count: int,
    seed: int,
    out: str | Path,
    workers: int = 1,
    shard_size: int = 1000,
    progress: bool = True,
) -> dict:
    """Write (or finish) a dataset of `count` scenarios to `out`; returns meta.json's content.

    Raises ValueError on a bad argument, or when `out` holds a dataset made with other settings.
    """
    from tqdm import tqdm

    if kind not in KINDS:
        raise ValueError(f"kind {kind!r} is not one of {', '.join(KINDS)}")
    for name, value in (("count", count), ("workers", workers), ("shard size", shard_size)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(".*.tmp*"):  # partial files of an interrupted run
        stale.unlink()
    settings = {"kind": kind, "seed": seed, "count": count, "shard_size": shard_size, "horizon": HORIZON}
    meta_path = out / META
    meta = {**settings, "shards": {}}
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        if any(old.get(key) != value for key, value in settings.items()):
            held = {key: old.get(key) for key in settings}
            raise ValueError(f"{out} already holds a different dataset {held}; choose another --out")
        meta["shards"] = old.get("shards", {})
    sizes = _shard_sizes(count, shard_size)
    # A shard counts as done when its file exists and meta.json recorded it.
    todo = [
        k
        for k in range(len(sizes))
        if not (shard_name(k) in meta["shards"] and (out / shard_name(k)).exists())
    ]
    jobs = [(kind, seed, k, sizes[k], str(out)) for k in todo]
    done = sum(sizes) - sum(sizes[k] for k in todo)
    bar = tqdm(total=count, initial=done, unit="scenario", disable=not progress, desc=f"{kind} -> {out}")
    with bar, Pool(workers) if workers > 1 else _InProcess() as pool:
        for index, discards, attempts in pool.imap_unordered(_shard_job, jobs):
            meta["shards"][shard_name(index)] = {"attempts": attempts, "discarded": discards}
            _write_json(meta_path, _with_totals(meta))
            bar.update(sizes[index])
    meta = _with_totals(meta)
    _write_json(meta_path, meta)
    return meta


def _with_totals(meta: dict) -> dict:
    """meta with the discard counts summed over the shards written so far."""
    total: Counter = Counter()
    for shard in meta["shards"].values():
        total.update(shard["discarded"])
    return {**meta, "discarded": dict(sorted(total.items()))}


class _InProcess:
    """The Pool interface for workers=1, without a process."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def imap_unordered(self, fn, jobs):
        return map(fn, jobs)


def read_shard(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {key: data[key] for key in data.files}


def _read_meta(directory: Path) -> dict:
    try:
        return json.loads((directory / META).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"{directory} is not a dataset (no readable {META}): {error}") from None


def load_dataset(directory: str | Path) -> dict[str, np.ndarray]:
    """All shards of a dataset concatenated (circles/rects NaN-padded to the widest shard)."""
    directory = Path(directory)
    meta = _read_meta(directory)
    sizes = _shard_sizes(meta["count"], meta["shard_size"])
    missing = [shard_name(k) for k in range(len(sizes)) if not (directory / shard_name(k)).exists()]
    if missing:
        raise ValueError(f"{directory} is incomplete ({len(missing)} shards missing); run generate again")
    return concatenate([read_shard(directory / shard_name(k)) for k in range(len(sizes))])


def concatenate(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Shards or datasets pooled into one (obstacle lists NaN-padded to the widest part)."""
    out = {}
    for key in parts[0]:
        arrays = [part[key] for part in parts]
        if key in ("circles", "rects"):
            width = max(a.shape[1] for a in arrays)
            arrays = [
                np.pad(a, ((0, 0), (0, width - a.shape[1]), (0, 0)), constant_values=np.nan) for a in arrays
            ]
        out[key] = np.concatenate(arrays)
    return out


def load_scenario(directory: str | Path, index: int) -> dict[str, np.ndarray]:
    """Scenario `index` of a dataset, reading only the shard that holds it."""
    directory = Path(directory)
    meta = _read_meta(directory)
    if not 0 <= index < meta["count"]:
        raise ValueError(f"index {index} is outside 0..{meta['count'] - 1}")
    shard, row = divmod(index, meta["shard_size"])
    path = directory / shard_name(shard)
    if not path.exists():
        raise ValueError(f"{path} is missing; run generate again to finish the dataset")
    return {key: value[row] for key, value in read_shard(path).items()}
