"""A model bundle driven the paper's way in the normalized frame: sample, reject collisions, pick one.

Evaluation needs the model's raw samples on many synthetic scenes at once, so it runs the
exported graphs (ONNX Runtime, or TorchScript) through the numpy sampler of
diffnav.diffusion with a `denoise(x, sigma, cond)` callable, batching several scenes into
one denoiser call with `map_index`, exactly as the server's dynamic batcher does.

Every selection rule of diffnav.diffusion.posterior (RULES) chooses on the same
samples, so the report can judge the paper's KDE, the scan and the posterior rules side by side without
sampling twice.
"""

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffnav.diffusion.edm import sigma_steps
from diffnav.diffusion.posterior import RULES, Choice, choose
from diffnav.diffusion.sampler import sample, warm_start
from diffnav.diffusion.selection import shortest_agreeing, usable_paths
from diffnav.paths import reanchor
from diffnav.scan_model import ScanModel, ScanPoints
from diffnav.train.data import network_scan  # numpy only: no torch


@dataclass
class Samples:
    """Samples of a batch of scenes and the one each selection rule chooses per scene."""

    poses: np.ndarray  # (M, S, N, 3) sampled poses (N = 1 for the localizer, HORIZON for joint)
    valid: np.ndarray  # (M, S) bool: collision-free on the raster (always True for the localizer)
    density: np.ndarray  # (M, S) KDE density of each sample's start pose
    scan_cost: np.ndarray  # (M, S) the scene's scan cost at each sample's start pose (diffnav.scan_model)
    choices: dict[str, list[Choice]]  # rule in RULES -> each scene's choice (start, modes)
    chosen: dict[str, np.ndarray]  # rule -> (M,) index of the path it returns (shortest from its start)
    seconds: dict[str, float]  # rule -> wall time to draw these samples and choose by that rule

    def best(self, rule: str = "kde") -> np.ndarray:
        """The path `rule` returns in each scene, re-anchored on its (possibly refined) start.  # (M, N, 3)"""
        chosen = self.chosen[rule]
        paths = self.poses[np.arange(len(chosen)), chosen].astype(np.float64)  # (M, N, 3)
        starts = np.stack([c.start for c in self.choices[rule]])  # (M, 3)
        return reanchor(paths, starts)


def select_samples(poses, valid, occupancy, scans, draw_s: float = 0.0) -> Samples:
    """Every rule's choice in each scene, each rule timed on its own so that its latency can be reported.

    # poses (M, S, N, 3), valid (M, S), occupancy (M, 64, 64), scans (M, R) normalized with inf = no
    hit; draw_s: the seconds it took to draw the samples (part of every rule's time). The measurement
    model of each raster is built once (the server caches it per map) and not counted.
    """
    starts = poses[:, :, 0]  # (M, S, 3)
    models = [ScanModel(occ) for occ in occupancy]
    points = [ScanPoints.from_scan(scan) for scan in scans]
    choices, chosen, seconds = {}, {}, {}
    for rule in RULES:
        t0 = time.perf_counter()
        choices[rule] = [
            choose(rule, s, v, m, p) for s, v, m, p in zip(starts, valid, models, points, strict=True)
        ]
        # The rule picks the start; the shortest usable path from that start is the plan (the engine's rule).
        chosen[rule] = np.array(
            [shortest_agreeing(q, v, c.index) for q, v, c in zip(poses, valid, choices[rule], strict=True)],
            np.int64,
        )
        seconds[rule] = draw_s + time.perf_counter() - t0
    cost = np.stack([m.cost(s, p) for m, s, p in zip(models, starts, points, strict=True)])  # (M, S)
    density = np.stack([c.density for c in choices["kde"]])
    return Samples(poses, valid, density, cost, choices, chosen, seconds)


class Navigator:
    """One bundle (localizer or joint model) with its graphs open."""

    def __init__(self, bundle_dir: Path, backend: str = "onnx", threads: int | None = None):
        from diffnav_export.manifest import verify_bundle
        from diffnav_server.engine.backends import load_graph

        self.path = Path(bundle_dir)
        self.manifest = m = verify_bundle(self.path)
        self.kind = m.kind
        self.horizon = m.horizon
        self.encoder = load_graph(backend, self.path, m.graphs["encoder"], threads=threads)
        self.denoiser = load_graph(backend, self.path, m.graphs["denoiser"], threads=threads)
        self.feature_names = [t.name for t in m.graphs["encoder"].outputs]
        self.schedule = m.schedule.edm()
        self.sampler = m.sampler  # the bundle's sampler defaults (solvers, steps)

    @property
    def ref(self) -> str:
        return self.manifest.ref

    def encode(self, occupancy: np.ndarray) -> dict[str, np.ndarray]:
        """Feature maps of a batch of rasters.  # (M, 64, 64) -> {name: (M, C, h, w)}"""
        occ = np.asarray(occupancy, dtype=np.float32)[:, None]  # (M, 1, 64, 64)
        return dict(zip(self.feature_names, self.encoder.run({"occupancy": occ}), strict=True))

    def denoise(self, x: np.ndarray, sigma: np.ndarray, cond: dict) -> np.ndarray:
        """The Denoiser callable of diffnav.diffusion.sampler.  # (B, N, 3), (B,) -> (B, N, 3)"""
        feeds = dict(cond, x=np.asarray(x, np.float32), sigma=np.asarray(sigma, np.float32))
        return self.denoiser.run(feeds)[0]

    def _cond(self, features, scans, goals, num_samples) -> dict:
        """Conditioning of M scenes, each repeated for its S samples (sample-major within a scene)."""
        num_maps = len(scans)
        cond = dict(features)
        cond["scan"] = np.repeat(network_scan(np.asarray(scans, np.float64)), num_samples, axis=0)  # (M*S, R)
        cond["map_index"] = np.repeat(np.arange(num_maps, dtype=np.int64), num_samples)  # (M*S,)
        if goals is not None:
            cond["goal"] = np.repeat(np.asarray(goals, np.float32), num_samples, axis=0)  # (M*S, 3)
        return cond

    def sample(
        self,
        occupancy: np.ndarray,
        scans: np.ndarray,
        num_samples: int,
        steps: int,
        rng: np.random.Generator,
        goals: np.ndarray | None = None,
    ) -> Samples:
        """Draw num_samples per scene from noise with `steps` sigma levels; reject collisions; let
        every selection rule choose.

        occupancy (M, 64, 64), scans (M, R) normalized (inf = no hit), goals (M, 3) for the joint model.
        """
        if (goals is None) != (self.kind == "localizer"):
            raise ValueError(f"a {self.kind} model {'takes' if goals is None else 'takes no'} goals")
        t0 = time.perf_counter()
        num_maps, occupancy = len(scans), np.asarray(occupancy)
        cond = self._cond(self.encode(occupancy), scans, goals, num_samples)
        shape = (num_maps * num_samples, self.horizon, 3)
        sigmas = sigma_steps(steps, self.schedule)
        x = sample(self.denoise, cond, shape, sigmas, rng, self.sampler.solver_for(steps))
        poses = x.reshape(num_maps, num_samples, self.horizon, 3)
        valid = self._valid(occupancy, poses)
        return select_samples(poses, valid, occupancy, np.asarray(scans), time.perf_counter() - t0)

    def _valid(self, occupancy: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Paths that miss the raster's obstacles and have no jump (selection.usable_paths, as the
        engine); the paper rejects none of the localizer's samples.  # (M, S)"""
        if self.kind == "localizer":
            return np.ones(poses.shape[:2], bool)
        return np.stack([usable_paths(p, occ) for p, occ in zip(poses, occupancy, strict=True)])

    def replan(
        self,
        features: dict[str, np.ndarray],
        scans: np.ndarray,
        goals: np.ndarray,
        previous: np.ndarray,
        rng: np.random.Generator,
        steps: int | None = None,
        sigma_start: float | None = None,
    ) -> np.ndarray:
        """Warm-started replans of M paths at once: noise `previous` to sigma_start, denoise in `steps`.

        features: `encode` of the M maps (computed once per run: the paper reuses the map
        encodings), scans (M, R), goals (M, 3), previous (M, N, 3) -> (M, N, 3).
        """
        sampler = self.manifest.sampler
        steps = sampler.replan_steps if steps is None else steps
        return warm_start(
            self.denoise,
            self._cond(features, scans, goals, 1),
            previous,
            sampler.replan_sigma if sigma_start is None else sigma_start,
            steps,
            self.schedule,
            rng,
            sampler.solver_for(steps),
        )


def find_bundles(models_dir: Path) -> dict[str, Path]:
    """Bundle directories under models_dir by kind, the newest of each kind (by manifest `created`)."""
    from diffnav_export.manifest import BundleError, read_manifest

    best: dict[str, tuple[str, Path]] = {}
    for manifest_path in sorted(Path(models_dir).glob("*/manifest.json")):
        try:
            m = read_manifest(manifest_path.parent)
        except BundleError:
            continue
        if m.kind not in best or m.created > best[m.kind][0]:
            best[m.kind] = (m.created, manifest_path.parent)
    return {kind: path for kind, (_, path) in best.items()}
