"""ONNX Runtime graphs: small calls on one single-threaded session, large ones split across several;
the same function either way."""

import numpy as np
from diffnav_server.engine import backends

ROW_INPUTS = ("x", "sigma", "scan", "goal", "map_index")  # per-sample inputs (the rest are per map)


def _feeds(rows: int, rng) -> dict:
    return {
        "x": rng.normal(0.0, 0.5, (rows, 32, 3)).astype(np.float32),
        "sigma": rng.uniform(0.01, 2.0, rows).astype(np.float32),
        "scan": rng.uniform(0.1, 4.0, (rows, 64)).astype(np.float32),
        "goal": rng.uniform(-0.9, 0.9, (rows, 3)).astype(np.float32),
        "map_index": np.zeros(rows, np.int64),
    }


def test_small_and_large_calls_agree(tiny_models_dir):
    encoder = backends.OrtGraph(tiny_models_dir / "joint" / "encoder.onnx", threads=2)
    graph = backends.OrtGraph(tiny_models_dir / "joint" / "denoiser.onnx", threads=2, row_inputs=ROW_INPUTS)
    assert [s.get_session_options().intra_op_num_threads for s in graph.singles] == [1, 1]
    assert graph.session is None  # split by rows: no intra-op-threaded session to build
    whole = backends.OrtGraph(tiny_models_dir / "joint" / "denoiser.onnx", threads=2)  # no row split
    assert whole.session.get_session_options().intra_op_num_threads == 2
    occ = (np.random.default_rng(0).random((1, 1, 64, 64)) < 0.1).astype(np.float32)
    features = dict(zip(encoder.output_names, encoder.run({"occupancy": occ}), strict=True))
    rows = backends.SMALL_CALL_ROWS + 8
    feeds = _feeds(rows, np.random.default_rng(1)) | features
    (large,) = graph.run(feeds)  # split across the two single-threaded sessions
    (intra,) = whole.run(feeds)  # one session with 2 intra-op threads
    np.testing.assert_allclose(large, intra, rtol=0, atol=1e-5)
    rows_of = lambda i: {k: v[i : i + 1] if k in ROW_INPUTS else v for k, v in feeds.items()}  # noqa: E731
    small = [graph.run(rows_of(i))[0] for i in range(0, rows, 7)]  # one row each: the 1-thread session
    np.testing.assert_allclose(np.concatenate(small), large[::7], rtol=0, atol=1e-5)
    single = backends.OrtGraph(tiny_models_dir / "joint" / "denoiser.onnx", threads=1)
    assert single.singles == [] and single.session is None  # one thread: one session
    assert single.run(feeds)[0].shape == large.shape
