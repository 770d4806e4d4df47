"""Inference backends that run one exported graph: ONNX Runtime (default) or TorchScript.

Both take and return numpy arrays keyed by the manifest's tensor names. onnxruntime and
torch are imported inside the constructors: the ONNX path never imports torch, and
importing this module stays cheap for the CLI.
"""

import importlib.util
import os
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

    With several intra-op threads, a second single-threaded session takes the calls of fewer
    than SMALL_CALL_ROWS rows (a replan is 1 row): their hundreds of small ops would each pay a
    thread hand-off that costs more than the op, and the other cores stay free for
    concurrent requests. Both sessions compute the same function; float32 sums may differ
    in the last bits between them.
    """

    def __init__(self, path: Path, threads: int | None = None, spin: bool = False):
        threads = threads or default_threads()
        self.session = _session(path, threads, spin)
        self.small = _session(path, 1, spin) if threads > 1 else self.session
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.output_names = [o.name for o in self.session.get_outputs()]
        self.providers = self.session.get_providers()

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        # Exporters may drop an input the graph does not use: feed only the ones it declares.
        feeds = {n: feeds[n] for n in self.input_names}
        rows = feeds[self.input_names[0]].shape[0]
        session = self.small if rows < SMALL_CALL_ROWS else self.session
        return session.run(self.output_names, feeds)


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
        return OrtGraph(Path(bundle_dir) / graph.onnx, threads=threads)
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
