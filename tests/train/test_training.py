"""Tiny training runs: the loss falls, resume is exact, runs load back, evaluation scores truth."""

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch

from diffnav.diffusion import EDMSchedule
from diffnav.nn import JointConfig, LocalizerConfig, build_model
from diffnav.nn.loss import EDMLoss
from diffnav.train.checkpoint import load_run
from diffnav.train.data import LocalizerStream, localization_scenes
from diffnav.train.evaluate import LocalizerEvaluator
from diffnav.train.loop import DistillationObjective, TrainConfig, Trainer
from diffnav.train.run import launch

TINY = LocalizerConfig(
    enc_width=8, enc_dilations=(1,), loc_channels=4, loc_size=16, width=32, depth=1, emb_dim=8
)


def make_trainer(run_dir, seed=0, lr=3e-3):
    torch.manual_seed(seed)
    model = build_model("localizer", TINY)
    stream = LocalizerStream("circles", maps=4, poses_per_map=8, rng=np.random.default_rng(seed))
    tcfg = TrainConfig(maps=4, per_map=8, lr=lr, warmup_steps=1)
    return Trainer(model, stream, None, run_dir, tcfg, EDMLoss(), torch.device("cpu"), {"seed": seed})


def fixed_loss(trainer, batch, sigma, noise) -> float:
    tensors = {k: torch.from_numpy(v) for k, v in batch.items()}
    with torch.no_grad():
        return trainer.objective(tensors, sigma, noise)[0].item()


def test_tiny_run_lowers_the_loss(tmp_path):
    torch.set_num_threads(1)
    trainer = make_trainer(tmp_path)
    batch = LocalizerStream("circles", 8, 8, np.random.default_rng(123)).next()  # a fixed held-out batch
    sigma, noise = EDMLoss().sample_noise(torch.from_numpy(batch["x0"]), torch.Generator().manual_seed(5))
    before = fixed_loss(trainer, batch, sigma, noise)
    for _ in range(200):
        trainer.train_step(trainer.stream.next())
    after = fixed_loss(trainer, batch, sigma, noise)
    assert after < 0.9 * before


def test_resume_continues_exactly(tmp_path):
    torch.set_num_threads(1)
    straight = make_trainer(tmp_path / "a")
    losses = [straight.train_step(straight.stream.next()) for _ in range(6)]

    first = make_trainer(tmp_path / "b")
    head = [first.train_step(first.stream.next()) for _ in range(3)]
    state = first.state_dict()
    resumed = make_trainer(tmp_path / "b", seed=99)  # different init and RNGs: the state must override them
    resumed.load_state_dict(state)
    tail = [resumed.train_step(resumed.stream.next()) for _ in range(3)]
    assert head + tail == losses
    for p, q in zip(straight.ema.parameters(), resumed.ema.parameters(), strict=True):
        torch.testing.assert_close(p, q, atol=0, rtol=0)


def test_fit_writes_a_run_that_load_run_restores(tmp_path):
    torch.set_num_threads(1)
    trainer = make_trainer(tmp_path / "run")
    trainer.tcfg.log_every = 2
    trainer.fit(minutes=0.02, progress=False)
    for name in ("checkpoint.pt", "model.pt", "info.json", "log.csv"):
        assert (tmp_path / "run" / name).is_file()
    model, info = load_run(tmp_path / "run")
    assert info["steps"] == trainer.step > 0
    occ = torch.from_numpy(trainer.stream.next()["occupancy"])
    with torch.no_grad():
        torch.testing.assert_close(model.encoder(occ)[0], trainer.ema.encoder(occ)[0])
    with pytest.raises(FileNotFoundError):
        load_run(tmp_path / "missing")


class OracleLocalizer(torch.nn.Module):
    """Denoises every sample of scene e to its true pose: the evaluator must then score 100%."""

    kind = "localizer"
    input_names = ("x", "sigma", "scan", "map_index", "loc_features")

    def __init__(self, truth: np.ndarray):
        super().__init__()
        self.encoder = lambda occ: (torch.zeros(occ.shape[0], 1, 2, 2),)
        self.denoiser = lambda x, sigma, scan, map_index, feats: torch.as_tensor(truth, dtype=torch.float32)[
            map_index
        ][:, None]


def test_localizer_evaluator_scores_the_truth_as_success():
    scenes = localization_scenes("circles", 3, np.random.default_rng(0))
    evaluator = LocalizerEvaluator(scenes, steps=3, schedule=EDMSchedule(), device="cpu", samples=4)
    figures = evaluator(OracleLocalizer(scenes["start"]))
    assert figures["loc_2pct"] == 1.0 and figures["raw_loc_2pct"] == 1.0
    assert figures["loc_2pct_scan"] == 1.0 and figures["loc_5pct_scan"] == 1.0
    shifted = scenes["start"] + np.array([0.06, 0.0, 0.0])  # 3% of the map width off in x
    figures = evaluator(OracleLocalizer(shifted))
    assert figures["loc_2pct"] == 0.0 and figures["loc_5pct"] == 1.0
    assert figures["loc_2pct_scan"] == 0.0 and figures["loc_5pct_scan"] == 1.0


class ClusterLocalizer(torch.nn.Module):
    """Denoises the first sample of each scene to its true pose and the others to the truth turned
    around: the KDE then picks the dense wrong cluster, the scan rule the true sample."""

    kind = "localizer"
    input_names = ("x", "sigma", "scan", "map_index", "loc_features")

    def __init__(self, truth: np.ndarray):
        super().__init__()
        self.encoder = lambda occ: (torch.zeros(occ.shape[0], 1, 2, 2),)
        self.truth = torch.as_tensor(truth, dtype=torch.float32)

    def denoiser(self, x, sigma, scan, map_index, feats):
        first = torch.ones_like(map_index, dtype=torch.bool)
        first[1:] = map_index[1:] != map_index[:-1]  # samples are scene-major
        poses = self.truth[map_index].clone()
        poses[~first, 2] = torch.remainder(poses[~first, 2], 2 * np.pi) - np.pi  # heading + pi, wrapped
        return poses[:, None]


def test_localizer_evaluator_reports_both_selection_rules():
    scenes = localization_scenes("circles", 3, np.random.default_rng(0))
    evaluator = LocalizerEvaluator(scenes, steps=2, schedule=EDMSchedule(), device="cpu", samples=5)
    figures = evaluator(ClusterLocalizer(scenes["start"]))
    assert figures["raw_loc_2pct"] == pytest.approx(1 / 5)
    assert figures["loc_2pct"] == 0.0 and figures["loc_5pct"] == 0.0  # KDE: the dense wrong cluster
    assert figures["loc_2pct_scan"] == 1.0 and figures["loc_5pct_scan"] == 1.0


def test_joint_config_round_trips_through_json():
    import json

    from diffnav.nn import config_from_dict

    config = JointConfig()
    assert config_from_dict("joint", json.loads(json.dumps(config.to_dict()))) == config


class OracleJoint(torch.nn.Module):
    """Denoises every sample of scene e to a given path: the evaluator must judge exactly that path."""

    kind = "joint"
    input_names = ("x", "sigma", "scan", "goal", "map_index", "loc_features", "plan_features")

    def __init__(self, paths: np.ndarray):
        super().__init__()
        feats = torch.zeros(len(paths), 1, 2, 2)
        self.encoder = lambda occ: (feats, feats)
        table = torch.as_tensor(paths, dtype=torch.float32)
        self.denoiser = lambda x, sigma, scan, goal, map_index, loc, plan: table[map_index]


def expert_scenes(count: int) -> dict:
    from collections import Counter

    from diffnav.sim.scenario import sample_scenario

    rng, scenes = np.random.default_rng(3), []
    while len(scenes) < count:
        scenario = sample_scenario("circles", rng, Counter())
        if scenario is not None:
            scenes.append(scenario)
    widest = max(len(s.world.circles) for s in scenes)
    return {
        "occupancy": np.stack([s.occupancy for s in scenes]),
        "circles": np.stack(
            [
                np.pad(s.world.circles, ((0, widest - len(s.world.circles)), (0, 0)), constant_values=np.nan)
                for s in scenes
            ]
        ),
        "rects": np.zeros((count, 0, 5)),
        "start": np.stack([s.start for s in scenes]),
        "goal": np.stack([s.goal for s in scenes]),
        "scan_noisy": np.stack([s.scan_noisy for s in scenes]),
        "path": np.stack([s.path for s in scenes]),
    }


def test_joint_evaluator_scores_the_expert_path_as_success():
    from diffnav.train.evaluate import JointEvaluator

    scenes = expert_scenes(2)
    evaluator = JointEvaluator(scenes, steps=2, schedule=EDMSchedule(), device="cpu", samples=3)
    figures = evaluator(OracleJoint(scenes["path"]))
    assert figures["success_2pct"] == 1.0 and figures["collision_free"] == 1.0
    assert figures["success_2pct_scan"] == 1.0 and figures["loc_2pct_scan"] == 1.0
    np.testing.assert_allclose(figures["length_ratio_median"], 1.0, rtol=1e-5)
    reversed_paths = scenes["path"][:, ::-1].copy()  # starts at the goal: not localized, does not reach it
    figures = evaluator(OracleJoint(reversed_paths))
    assert figures["success_5pct"] == 0.0 and figures["loc_5pct"] == 0.0
    assert figures["success_5pct_scan"] == 0.0 and figures["loc_5pct_scan"] == 0.0


def test_joint_branch_starts_from_a_localizer():
    config = JointConfig(
        loc=TINY,
        plan_width=8,
        plan_dilations=(1,),
        plan_channels=4,
        channels=(8, 8, 16, 16),
        groups=4,
        cond_dim=16,
        emb_dim=8,
    )
    localizer = build_model("localizer", config.loc)
    joint = build_model("joint", config)
    joint.init_from_localizer(localizer)
    for a, b in zip(localizer.encoder.loc.parameters(), joint.encoder.loc.parameters(), strict=True):
        torch.testing.assert_close(a, b, atol=0, rtol=0)
    for a, b in zip(
        localizer.denoiser.net.branch.parameters(), joint.denoiser.net.branch.parameters(), strict=True
    ):
        torch.testing.assert_close(a, b, atol=0, rtol=0)
    with pytest.raises(ValueError):
        joint.init_from_localizer(build_model("localizer", LocalizerConfig()))


def _teacher(depth: int = 3, seed: int = 4):
    """A tiny localizer with `depth` residual blocks and non-trivial weights (the output layer too)."""
    torch.manual_seed(seed)
    teacher = build_model("localizer", replace(TINY, depth=depth)).eval()
    with torch.no_grad():
        for p in teacher.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return teacher


def _denoise(model, batch, sigma, noise):
    tensors = {k: torch.from_numpy(v) for k, v in batch.items()}
    x = EDMLoss().add_noise(tensors["x0"], sigma, noise)
    with torch.no_grad():
        features = model.encoder(tensors["occupancy"])
        return model.denoiser(x, sigma, tensors["scan"], tensors["map_index"], *features)


def test_student_starts_as_the_teacher_without_its_last_blocks():
    teacher = _teacher(depth=3)
    student = build_model("localizer", replace(TINY, depth=1))
    student.init_from_teacher(teacher)
    truncated = copy.deepcopy(teacher)
    truncated.denoiser.net.branch.blocks = torch.nn.Sequential(truncated.denoiser.net.branch.blocks[0])
    batch = LocalizerStream("circles", 3, 5, np.random.default_rng(2)).next()
    sigma, noise = EDMLoss().sample_noise(torch.from_numpy(batch["x0"]), torch.Generator().manual_seed(3))
    torch.testing.assert_close(
        _denoise(student, batch, sigma, noise), _denoise(truncated, batch, sigma, noise)
    )
    assert not torch.allclose(_denoise(student, batch, sigma, noise), _denoise(teacher, batch, sigma, noise))
    with pytest.raises(ValueError):
        build_model("localizer", replace(TINY, depth=4)).init_from_teacher(teacher)  # deeper than the teacher
    with pytest.raises(ValueError):
        build_model("localizer", replace(TINY, width=16)).init_from_teacher(teacher)


def test_distillation_targets_the_teachers_output(tmp_path):
    torch.set_num_threads(1)
    teacher = _teacher(depth=2)
    batch = LocalizerStream("circles", 8, 8, np.random.default_rng(123)).next()
    sigma, noise = EDMLoss().sample_noise(torch.from_numpy(batch["x0"]), torch.Generator().manual_seed(5))
    twin = make_trainer(tmp_path / "twin")
    twin.model = copy.deepcopy(teacher)
    twin.objective = DistillationObjective(twin.model, teacher, EDMLoss())
    assert fixed_loss(twin, batch, sigma, noise) == 0.0  # the teacher itself: nothing to learn
    torch.manual_seed(0)
    student = build_model("localizer", replace(TINY, depth=1))
    student.init_from_teacher(teacher)
    stream = LocalizerStream("circles", maps=4, poses_per_map=8, rng=np.random.default_rng(0))
    tcfg = TrainConfig(maps=4, per_map=8, lr=3e-3, warmup_steps=1)
    trainer = Trainer(
        student,
        stream,
        None,
        tmp_path / "s",
        tcfg,
        EDMLoss(),
        torch.device("cpu"),
        {"seed": 0},
        teacher=teacher,
    )
    assert isinstance(trainer.objective, DistillationObjective)
    before = fixed_loss(trainer, batch, sigma, noise)
    for _ in range(150):
        trainer.train_step(trainer.stream.next())
    assert fixed_loss(trainer, batch, sigma, noise) < 0.7 * before
    assert all(p.grad is None for p in teacher.parameters())  # the teacher stays as it was


def test_distilled_run_resumes_with_its_recorded_teacher(tmp_path):
    torch.set_num_threads(1)
    teacher = make_trainer(tmp_path / "teacher")
    teacher.model = _teacher(depth=2)
    teacher.ema = copy.deepcopy(teacher.model)
    (tmp_path / "teacher").mkdir()
    teacher.save()  # a run directory that load_run reads
    common = dict(
        kind="localizer",
        data=None,
        seed=0,
        device="cpu",
        threads=1,
        eval_data=None,
        init_localizer=None,
        maps=2,
        per_map=4,
        eval_every=10.0,
        eval_scenes=2,
        progress=False,
    )
    launch(
        out=tmp_path / "student",
        resume=False,
        minutes=0.01,
        distill_from=tmp_path / "teacher",
        depth=1,
        **common,
    )
    model, info = load_run(tmp_path / "student")
    assert model.config.depth == 1 and info["distill_from"] == str(tmp_path / "teacher")
    steps = info["steps"]
    launch(
        out=tmp_path / "student", resume=True, minutes=0.01, worlds="both", **common
    )  # no --distill-from: the recorded one; wider worlds from here on
    _, info = load_run(tmp_path / "student")
    assert info["steps"] > steps and info["distill_from"] == str(tmp_path / "teacher")
    assert [run["worlds"] for run in info["runs"]] == ["circles", "both"]
    assert info["data"]["train"].startswith("on-the-fly both worlds")
    with pytest.raises(ValueError):
        launch(out=tmp_path / "x", resume=False, minutes=0.01, distill_from=None, depth=1, **common)
    with pytest.raises(ValueError):
        launch(
            **(common | {"kind": "joint"}),
            out=tmp_path / "y",
            resume=False,
            minutes=0.01,
            distill_from=tmp_path / "teacher",
        )
    with pytest.raises(ValueError, match="--worlds"):
        launch(**(common | {"kind": "joint"}), out=tmp_path / "z", resume=False, minutes=0.01, worlds="rects")
