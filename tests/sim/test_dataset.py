"""Datasets: the table's keys and shapes, consistent contents, byte-identical and resumable shards."""

import json

import numpy as np
from typer.testing import CliRunner

from diffnav.constants import HORIZON, NUM_RAYS
from diffnav.sim.cli import app
from diffnav.sim.dataset import concatenate, generate, load_dataset, shard_name
from diffnav.sim.lidar import raycast
from diffnav.sim.worlds import World, rasterize

TABLE = {
    "occupancy": ((64, 64), np.uint8),
    "circles": ((None, 3), np.float32),
    "rects": ((None, 5), np.float32),
    "start": ((3,), np.float32),
    "goal": ((3,), np.float32),
    "scan_clean": ((NUM_RAYS,), np.float32),
    "scan_noisy": ((NUM_RAYS,), np.float32),
    "path": ((HORIZON, 3), np.float32),
}


def _files(directory) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def test_same_seed_same_bytes_with_1_and_2_workers_and_resume(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    generate("both", 7, seed=11, out=one, workers=1, shard_size=3, progress=False)
    generate("both", 7, seed=11, out=two, workers=2, shard_size=3, progress=False)
    files = _files(one)
    assert sorted(files) == ["meta.json", shard_name(0), shard_name(1), shard_name(2)]
    assert files == _files(two)
    # An interrupted run: the last shard never got written (nor recorded); the rerun finishes it.
    (two / shard_name(2)).unlink()
    meta = json.loads((two / "meta.json").read_text())
    del meta["shards"][shard_name(2)]
    (two / "meta.json").write_text(json.dumps(meta))
    before = (two / shard_name(0)).stat().st_mtime_ns
    generate("both", 7, seed=11, out=two, workers=1, shard_size=3, progress=False)
    assert _files(two) == files
    assert (two / shard_name(0)).stat().st_mtime_ns == before  # done shards are not redone
    other = tmp_path / "other"
    generate("both", 3, seed=12, out=other, workers=1, shard_size=3, progress=False)
    assert _files(other)[shard_name(0)] != files[shard_name(0)]


def test_loaded_arrays_follow_the_table_and_agree_with_each_other(tmp_path):
    generate("both", 5, seed=2, out=tmp_path, shard_size=2, progress=False)
    data = load_dataset(tmp_path)
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert {k: meta[k] for k in ("kind", "seed", "count", "shard_size", "horizon")} == {
        "kind": "both",
        "seed": 2,
        "count": 5,
        "shard_size": 2,
        "horizon": HORIZON,
    }
    assert isinstance(meta["discarded"], dict)
    for key, (shape, dtype) in TABLE.items():
        assert data[key].dtype == dtype and data[key].shape[0] == 5
        assert all(want in (None, got) for want, got in zip(shape, data[key].shape[1:], strict=True)), key
    np.testing.assert_array_equal(data["path"][:, 0], data["start"])
    np.testing.assert_allclose(data["path"][:, -1, :2], data["goal"][:, :2], atol=1e-6)
    for i in range(5):
        circles = data["circles"][i][~np.isnan(data["circles"][i, :, 0])]
        rects = data["rects"][i][~np.isnan(data["rects"][i, :, 0])]
        world = World(circles=circles, rects=rects)
        # float32 storage may flip a cell whose center sits on an obstacle's edge; none here.
        np.testing.assert_array_equal(data["occupancy"][i], rasterize(world))
        expected = raycast(data["occupancy"][i], data["start"][i].astype(np.float64))
        np.testing.assert_allclose(data["scan_clean"][i], expected, rtol=1e-5, atol=1e-5)
        hits = np.isfinite(data["scan_clean"][i])
        np.testing.assert_array_equal(np.isfinite(data["scan_noisy"][i]), hits)
        assert 0 < np.abs(data["scan_noisy"][i][hits] - data["scan_clean"][i][hits]).max() < 0.1


def test_cli_generate_show_and_bad_arguments(tmp_path):
    runner = CliRunner()
    out = tmp_path / "data"
    result = runner.invoke(app, ["generate", "--kind", "circles", "--count", "2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    png = tmp_path / "scene.png"
    result = runner.invoke(app, ["show", str(out), "--index", "1", "--out", str(png)])
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = [
        ["generate", "--kind", "hexagons", "--count", "2", "--out", str(tmp_path / "x")],
        ["generate", "--kind", "circles", "--count", "0", "--out", str(tmp_path / "x")],
        ["generate", "--kind", "circles", "--count", "2", "--workers", "0", "--out", str(tmp_path / "x")],
        ["generate", "--kind", "rects", "--count", "2", "--out", str(out)],  # out holds another dataset
        ["show", str(out), "--index", "5", "--out", str(png)],
        ["show", str(tmp_path / "nothing"), "--out", str(png)],
        ["show", str(out), "--out", str(tmp_path / "no" / "such" / "dir.png")],
    ]
    for args in bad:
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        assert result.exception is None or isinstance(result.exception, SystemExit)


def test_datasets_pool_with_their_obstacle_lists_padded():
    # Two families' datasets as `diffnav train --data A --data B` pools them: every scene kept in
    # order, the narrower obstacle list NaN-padded, its own entries unchanged.
    rng = np.random.default_rng(0)
    a = {"path": rng.random((3, HORIZON, 3)), "circles": rng.random((3, 2, 3))}
    b = {"path": rng.random((2, HORIZON, 3)), "circles": rng.random((2, 5, 3))}
    pooled = concatenate([a, b])
    assert np.array_equal(pooled["path"], np.concatenate([a["path"], b["path"]]))
    assert pooled["circles"].shape == (5, 5, 3)
    assert np.array_equal(pooled["circles"][:3, :2], a["circles"])
    assert np.isnan(pooled["circles"][:3, 2:]).all()
    assert np.array_equal(pooled["circles"][3:], b["circles"])
