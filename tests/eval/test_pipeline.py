"""The evaluation end to end on a handful of scenes with tiny random models, and its building blocks."""

import json

import numpy as np
import pytest
from diffnav_eval.calibration import REAL_MAPS_ROW
from diffnav_eval.cli import DEFAULT_MAPS_DIR as MAPS_DIR
from diffnav_eval.closed_loop import follow
from diffnav_eval.evaluate import run_evaluation
from diffnav_eval.report import SCAN_RULE
from diffnav_eval.table1 import _judge
from diffnav_eval.testsets import scenarios
from PIL import Image

from diffnav.constants import HORIZON
from diffnav.diffusion.posterior import RULES


@pytest.fixture(scope="module")
def report(tiny_models_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("reports")
    results = run_evaluation(
        tiny_models_dir,
        out,
        scenes=2,
        closed_loop_frames=12,
        robot_scenes=2,
        robot_speeds=(1.0,),
        real_poses=2,
        samples=4,
        table_steps=(1, 2),
        curve_steps=(1, 2),
        maps_dir=MAPS_DIR,
        command="pytest",
        log=lambda _: None,
    )
    return out, results


def test_report_has_every_section_and_picture(report):
    out, results = report
    text = (out / "README.md").read_text()
    for header in (
        "## Where diffusion wins and where it loses",
        "## Table I",
        "## Fig. 6",
        "## Ambiguity",
        "## Calibration",
        "## Closed loop",
        "## Robots driving their own sessions",
        "## Real nav2 maps",
        "## The classical baseline",
    ):
        assert header in text
    assert set(results["figures"]) == {
        "table1",
        "curves",
        "calibration",
        "ambiguity",
        "closed_loop",
        "robots",
        "real_maps",
    }
    for name in results["figures"].values():
        assert f"]({name})" in text
        with Image.open(out / name) as image:
            assert image.format == "PNG" and min(image.size) > 200
    saved = json.loads((out / "results.json").read_text())
    assert saved["meta"]["models"] == ["localizer@test", "joint@test"]
    assert SCAN_RULE in text  # the one sentence that says what the second rule is
    # Deterministic bundles: one solver, no stochastic one.
    euler = "Euler (N denoiser calls for N steps)"
    assert f"Samplers: localizer@test: {euler}; joint@test: {euler}." in text


def test_report_numbers_round_trip_from_results(report):
    out, results = report
    text = (out / "README.md").read_text()
    for kind, fam in results["table1"].items():
        assert fam["scenes"] == 2
        assert all([r["steps"] for r in fam["diffusion"][rule]] == [1, 2] for rule in RULES)
        # Cells: N_iter=1 KDE, N_iter=1 scan, N_iter=2 KDE, N_iter=2 scan, classical.
        figures = [fam["diffusion"][rule][i]["success_0.02"] for i in range(2) for rule in RULES]
        cells = [f"{100 * x:.1f}" for x in [*figures, fam["classical"]["success_0.02"]]]
        rows = [line for line in text.splitlines() if line.startswith(f"| {kind} | 2% |")]
        assert len(rows) == 1 and rows[0] == f"| {kind} | 2% | " + " | ".join(cells) + " |"
    for by_rule in results["closed_loop"].values():
        assert set(by_rule) == set(RULES)
        assert all(s["runs"] == 2 and s["mean_frames"] <= 12 for s in by_rule.values())
    for row in results["ambiguity"]:
        assert all(f"{rule}_pick_mode" in row for rule in RULES)
        assert len(row["mode_weights"]) == row["modes"] and sum(row["mode_weights"]) <= 1 + 1e-9
    for kind, r in results["calibration"].items():
        answers = 2 * len(results["real_maps"]) if kind == REAL_MAPS_ROW else 2  # 2 poses a map
        assert r["answers"] == answers and sum(b["count"] for b in r["bins"]) == answers, kind
    confident = [c for row in results["real_maps"] for c in row["posterior_confidence"]]
    assert results["calibration"][REAL_MAPS_ROW]["share_high"] == np.mean(np.array(confident) >= 0.9)
    for kind, by_speed in results["robots"].items():
        s = by_speed["1.0"]
        assert s["runs"] == 2 and s["localized"] <= 2, kind
        assert f"| {kind} | 1.0 | 2 | {100 * s['success']:.1f}% |" in text
    assert all(f"diffusion_{rule}_loc_0.02" in results["real_maps"][0] for rule in RULES)
    verdicts = [line for line in text.splitlines() if line.startswith("- Joint localization")]
    assert len(verdicts) == 6 and all(("wins" in v) or ("loses" in v) or ("tie" in v) for v in verdicts)


def test_classical_candidates_cover_every_ambiguous_mode(report):
    _, results = report
    for row in results["ambiguity"]:
        assert row["classical_candidates"]["fraction_modes_hit"] == 1.0, row["scene"]
        assert row["classical_best"]["modes_hit"] == 1


def test_judge_applies_the_paper_rules():
    s = scenarios("circles", 1, seed=5)
    expert = s[0].path
    exact = _judge(s, [expert])
    assert exact["success_0.02"] == 1.0 and exact["success_0.05"] == 1.0
    assert exact["length_increase"] == pytest.approx(0.0, abs=1e-12)
    # The same path with its start pose 3% of the map width off in x: fails 2%, passes 5%.
    shifted = expert.copy()
    shifted[0, 0] += 0.03 * 2.0
    off = _judge(s, [shifted])
    assert off["success_0.02"] == 0.0 and off["failures"]["not_localized"] == 1
    assert off["success_0.05"] == 1.0
    assert _judge(s, [None])["failures"]["no_path"] == 1


def test_follow_moves_at_constant_speed_along_the_plan_and_stops_at_its_end():
    t = np.linspace(0.0, 1.0, HORIZON)
    straight = np.stack([t - 0.5, np.zeros(HORIZON), np.full(HORIZON, 0.3)], axis=1)  # length 1
    # An L from (0, 0): 0.5 along x (16 poses), then up along y (16 more), heading 0 then pi/2.
    leg = np.linspace(0.0, 0.5, 16)
    corner = np.concatenate(
        [
            np.stack([leg, np.zeros(16), np.zeros(16)], axis=1),
            np.stack([np.full(16, 0.5), leg + leg[1], np.full(16, np.pi / 2)], axis=1)[: HORIZON - 16],
        ]
    )
    steps, rests = follow(np.stack([straight, corner]), 0.01)
    # Within the first segment: the finite difference of the first two poses, scaled to the speed.
    np.testing.assert_allclose(steps[0], [0.01, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rests[0, 0], [-0.49, 0.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(np.diff(rests[0, :, 0]), 0.99 / (HORIZON - 1))
    np.testing.assert_allclose(rests[0, -1], straight[-1])
    # Past the corner: 0.7 along the L is 0.5 in x, then 0.2 in y.
    steps, rests = follow(corner[None], 0.7)
    np.testing.assert_allclose(rests[0, 0, :2], [0.5, 0.2], atol=1e-9)
    np.testing.assert_allclose(steps[0], [0.5, 0.2, np.pi / 2], atol=1e-9)
    # Asked for more than is left: it stops at the end, and the rest of the plan is that pose.
    steps, rests = follow(np.stack([straight, corner]), 5.0)
    np.testing.assert_allclose(rests[0], np.repeat(straight[-1:], HORIZON, axis=0), atol=1e-12)
    np.testing.assert_allclose(steps[0], straight[-1] - straight[0], atol=1e-12)
