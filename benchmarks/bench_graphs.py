"""Per-call time of each bundled denoiser graph in ONNX Runtime, on 1 and on 2 intra-op threads.

    .venv/bin/python benchmarks/bench_graphs.py [--models-dir models] [--json]

What a plan (9 calls of 64 paths), a replan (1 call of 1 path) and a localize (19 calls of
512 poses) are made of, and how well each graph uses a second core.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_engine import _median_ms  # noqa: E402  (a script beside this one)

CASES = (("joint", 64), ("joint", 1), ("localizer", 512))  # (bundle, rows per call)


def _feeds(bundle: Path, rows: int, threads: int):
    """A session of the bundle's denoiser and random feeds for `rows` samples on one encoded map."""
    import onnxruntime as ort
    from diffnav_export.manifest import verify_bundle

    manifest = verify_bundle(bundle)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    encoder = ort.InferenceSession(str(bundle / manifest.graphs["encoder"].onnx), opts)
    denoiser = ort.InferenceSession(str(bundle / manifest.graphs["denoiser"].onnx), opts)
    rng = np.random.default_rng(0)
    occupancy = (rng.random((1, 1, manifest.map_size, manifest.map_size)) < 0.1).astype(np.float32)
    names = [o.name for o in encoder.get_outputs()]
    feeds = dict(zip(names, encoder.run(None, {"occupancy": occupancy}), strict=True))
    feeds |= {
        "x": rng.normal(0.0, 0.3, (rows, manifest.horizon, 3)).astype(np.float32),
        "sigma": np.full(rows, 0.5, np.float32),
        "scan": rng.uniform(0.5, 4.0, (rows, manifest.num_rays)).astype(np.float32),
        "goal": np.zeros((rows, 3), np.float32),
        "map_index": np.zeros(rows, np.int64),
    }
    return denoiser, {i.name: feeds[i.name] for i in denoiser.get_inputs()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models-dir", type=Path, default=ROOT / "models")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = {}
    for kind, rows in CASES:
        for threads in (1, 2):
            session, feeds = _feeds(args.models_dir / kind, rows, threads)
            call = lambda s=session, f=feeds: s.run(None, f)  # noqa: E731
            results[f"{kind}_{rows}_rows_{threads}_threads_ms"] = _median_ms(call, 15)
    if args.json:
        print(json.dumps(results, indent=2))
        return
    for key, value in results.items():
        print(f"{key:36s} {value:.2f}")


if __name__ == "__main__":
    main()
