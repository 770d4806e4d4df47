"""Inference backends that run one exported graph: ONNX Runtime (default) or TorchScript.

Both take and return numpy arrays keyed by the manifest's tensor names. onnxruntime and
torch are imported inside the constructors: the ONNX path never imports torch, and
importing this module stays cheap for the CLI.
"""

import importlib.util
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

BACKENDS = ("onnx", "torchscript")


def default_threads() -> int:
    """Intra-op threads per graph: all cores, but at most 4 (batches here are small)."""
    return max(1, min(4, os.cpu_count() or 1))


def torch_available() -> bool:
    return importlib.util.find_spec("torch") is not None


SMALL_CALL_ROWS = 32  # calls with fewer rows (first input's batch axis) run on one thread


def _session(path: Path, threads: int, spin: bool):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Spinning threads burn the cores that concurrent requests need for their numpy work.
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
    wanted = ("CUDAExecutionProvider", "CPUExecutionProvider")
    providers = [p for p in wanted if p in ort.get_available_providers()]
    return ort.InferenceSession(str(path), opts, providers=providers)


class OrtGraph:
    """ONNX Runtime sessions of one graph; CUDA provider first when the installed runtime has it.

    With several threads, calls of fewer than SMALL_CALL_ROWS rows (a replan is 1 row) run on
    one single-threaded session: their hundreds of small ops would each pay a thread hand-off
    that costs more than the op. Larger calls of a graph with per-row inputs (`row_inputs`,
    the manifest's `B` axis) are split into one slice of rows per thread, each run on its own
    single-threaded session at the same time (ONNX Runtime releases the GIL): the exported
    denoisers' small MatMuls gain little from intra-op threads (joint, 64 paths: 24 ms on 1
    thread, 19-22 ms on 2), but two slices run side by side. Other graphs use intra-op
    threads. Every path computes the same function; float32 sums may differ in the last bits.
    """

    def __init__(
        self, path: Path, threads: int | None = None, spin: bool = False, row_inputs: tuple[str, ...] = ()
    ):
        self.threads = threads or default_threads()
        self.small = _session(path, 1, spin)  # every call with one thread, small calls with several
        self.input_names = [i.name for i in self.small.get_inputs()]
        self.output_names = [o.name for o in self.small.get_outputs()]
        self.row_inputs = [n for n in self.input_names if n in row_inputs]
        self.providers = self.small.get_providers()
        split = self.threads > 1 and bool(self.row_inputs)
        more = [_session(path, 1, spin) for _ in range(self.threads - 1)] if split else []
        self.singles = [self.small, *more] if split else []  # one per slice of rows
        # Intra-op threads only where large calls cannot be split by rows.
        self.session = _session(path, self.threads, spin) if self.threads > 1 and not split else None
        self._pool = ThreadPoolExecutor(self.threads - 1) if split else None

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        # Exporters may drop an input the graph does not use: feed only the ones it declares.
        feeds = {n: feeds[n] for n in self.input_names}
        rows = feeds[self.input_names[0]].shape[0]
        if self.threads == 1 or rows < SMALL_CALL_ROWS:
            return self.small.run(self.output_names, feeds)
        if self._pool is None:
            return self.session.run(self.output_names, feeds)
        bounds = np.linspace(0, rows, self.threads + 1).astype(int)  # (threads + 1,) row slices
        parts = [
            feeds | {n: feeds[n][lo:hi] for n in self.row_inputs}
            for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)
        ]
        futures = [
            self._pool.submit(s.run, self.output_names, p)
            for s, p in zip(self.singles[1:], parts[1:], strict=True)
        ]
        outs = [self.small.run(self.output_names, parts[0]), *(f.result() for f in futures)]
        return [np.concatenate(o) for o in zip(*outs, strict=True)]


class TorchScriptGraph:
    """One TorchScript module (only when torch is installed)."""

    def __init__(
        self, path: Path, input_names: list[str], output_names: list[str], threads: int | None = None
    ):
        import torch

        torch.set_num_threads(threads or default_threads())
        self._torch = torch
        self.module = torch.jit.load(str(path), map_location="cpu").eval()
        self.input_names = list(input_names)
        self.output_names = list(output_names)
        self.providers = ["torchscript-cpu"]

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        torch = self._torch
        with torch.inference_mode():
            out = self.module(*(torch.from_numpy(np.ascontiguousarray(feeds[n])) for n in self.input_names))
        out = out if isinstance(out, tuple | list) else (out,)
        return [t.numpy() for t in out]


def load_graph(backend: str, bundle_dir: Path, graph, threads: int | None = None):
    """Open the `graph` (a manifest GraphSpec) of a bundle with the named backend."""
    if backend == "onnx":
        rows = tuple(t.name for t in graph.inputs if t.shape and t.shape[0] == "B")
        return OrtGraph(Path(bundle_dir) / graph.onnx, threads=threads, row_inputs=rows)
    if backend == "torchscript":
        if not torch_available():
            raise RuntimeError("the torchscript backend needs torch, which is not installed")
        if graph.torchscript is None:
            raise RuntimeError("the bundle has no TorchScript file")
        return TorchScriptGraph(
            Path(bundle_dir) / graph.torchscript,
            [t.name for t in graph.inputs],
            [t.name for t in graph.outputs],
            threads=threads,
        )
    raise ValueError(f"unknown backend {backend!r} (expected one of {BACKENDS})")
