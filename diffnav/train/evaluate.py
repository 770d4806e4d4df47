"""Held-out evaluation during training: the paper's protocol on a few dozen scenes.

64 samples per scene from the numpy sampler (the same code the server runs), driven by the
torch model wrapped as `denoise(x, sigma, cond)`; samples that collide with the raster or
jump between poses are rejected (selection.usable_paths), each selection rule picks one
(diffnav.diffusion.selection: the paper's KDE, and the scan rule, the sample whose start
pose the scan fits best), and diffnav.metrics judges both picks. The KDE's figures keep
their original keys (the training curves and model cards read them); the scan rule's
carry the suffix "_scan". All scenes of an evaluation go through one sampler call:
`map_index` batches their maps.
"""

import numpy as np
import torch

from diffnav.diffusion import (
    EDMSchedule,
    kde_select,
    sample,
    scan_select,
    shortest_agreeing,
    sigma_steps,
    usable_paths,
)
from diffnav.metrics import evaluate_plan, localization_ok, path_length
from diffnav.scan_model import scan_costs
from diffnav.sim.worlds import World

SUFFIX = {"kde": "", "scan": "_scan"}  # selection rule -> suffix of its figures' keys


def scene_world(scenes: dict, index: int) -> World:
    """The exact obstacles of dataset scene `index` (rows of NaN are padding)."""
    circles, rects = scenes["circles"][index], scenes["rects"][index]
    return World(circles=circles[~np.isnan(circles[:, 0])], rects=rects[~np.isnan(rects[:, 0])])


def torch_denoiser(model, device):
    """The torch model as the sampler's `denoise(x, sigma, cond)` callable (numpy in, numpy out)."""
    names = model.input_names[2:]

    def denoise(x: np.ndarray, sigma: np.ndarray, cond: dict) -> np.ndarray:
        with torch.no_grad():
            args = [torch.as_tensor(cond[n], device=device) for n in names]
            out = model.denoiser(
                torch.as_tensor(x, device=device), torch.as_tensor(sigma, device=device), *args
            )
        return out.cpu().numpy()

    return denoise


def model_cond(model, occupancy, scan, goal, samples: int, device) -> dict:
    """Conditioning dict for `samples` draws per scene: maps encoded once, rows picked by map_index."""
    from diffnav.train.data import network_scan

    with torch.no_grad():
        occ = torch.as_tensor(np.asarray(occupancy, np.float32)[:, None], device=device)  # (E, 1, 64, 64)
        features = [f.cpu().numpy() for f in model.encoder(occ)]
    map_index = np.repeat(np.arange(len(occupancy)), samples)  # (E * S,)
    cond = {"scan": network_scan(np.asarray(scan))[map_index], "map_index": map_index}
    if goal is not None:
        cond["goal"] = np.asarray(goal, np.float32)[map_index]
    names = [n for n in model.input_names if n.endswith("_features")]
    cond.update(zip(names, features, strict=True))
    return cond


def select(samples: np.ndarray, occupancy: np.ndarray, scans: np.ndarray) -> dict[str, np.ndarray]:
    """Each rule's choice per scene among the usable samples, the shortest path from its start.

    # (E, S, N, 3), (E, 64, 64), (E, R) normalized with inf = no hit -> {rule: (E, N, 3)}
    """
    chosen: dict[str, list] = {rule: [] for rule in SUFFIX}
    costs = scan_costs(occupancy, scans, samples[:, :, 0])  # (E, S)
    for paths, occ, cost in zip(samples, occupancy, costs, strict=True):
        valid = usable_paths(paths, occ)  # (S,)
        for rule, index in (("kde", kde_select(paths[:, 0], valid)[0]), ("scan", scan_select(cost, valid))):
            chosen[rule].append(paths[shortest_agreeing(paths, valid, index)])  # shortest from that start
    return {rule: np.stack(c) for rule, c in chosen.items()}


class HeldOutEvaluator:
    """What both evaluators share: the held-out scenes and how their samples are drawn."""

    def __init__(
        self, scenes: dict, steps: int, schedule: EDMSchedule, device, samples: int = 64, seed: int = 0
    ):
        self.scenes, self.steps, self.schedule, self.device = scenes, steps, schedule, device
        self.samples, self.seed = samples, seed

    def draw(self, model, goal: np.ndarray | None, horizon: int) -> np.ndarray:
        """`samples` draws per scene from the numpy sampler, seeded.  # -> (E, S, horizon, 3)"""
        occ = self.scenes["occupancy"]
        cond = model_cond(model, occ, self.scenes["scan_noisy"], goal, self.samples, self.device)
        x = sample(
            torch_denoiser(model, self.device),
            cond,
            (len(occ) * self.samples, horizon, 3),
            sigma_steps(self.steps, self.schedule),
            np.random.default_rng(self.seed),
        )
        return x.reshape(len(occ), self.samples, horizon, 3)


class LocalizerEvaluator(HeldOutEvaluator):
    """Global localization on held-out scenes: success within 2% and 5% (x, y, heading)."""

    def __call__(self, model) -> dict:
        occ, start = self.scenes["occupancy"], self.scenes["start"]
        x = self.draw(model, None, 1)  # (E, S, 1, 3)
        raw = x[:, :, 0].reshape(-1, 3)
        raw_truth = np.repeat(start, self.samples, axis=0)
        figures = {
            "raw_loc_2pct": float(np.mean(localization_ok(raw, raw_truth, 0.02))),
            "scenes": len(occ),
            "samples": self.samples,
            "steps": self.steps,
        }
        for rule, chosen in select(x, occ, self.scenes["scan_noisy"]).items():
            for tol in (0.02, 0.05):
                ok = localization_ok(chosen[:, 0], start, tol)  # (E,)
                figures[f"loc_{round(tol * 100)}pct{SUFFIX[rule]}"] = float(np.mean(ok))
        return figures


class JointEvaluator(HeldOutEvaluator):
    """Joint localization and planning on held-out expert scenes: the paper's success and path length."""

    def __call__(self, model) -> dict:
        s = self.scenes
        occ = s["occupancy"]
        x = self.draw(model, s["goal"], s["path"].shape[1])  # (E, S, N, 3)
        picks = select(x, occ, s["scan_noisy"])
        figures = {"scenes": len(occ), "samples": self.samples, "steps": self.steps}
        for rule, chosen in picks.items():  # (E, N, 3) each
            figures |= {f"{k}{SUFFIX[rule]}": v for k, v in self._judge(chosen).items()}
        return figures

    def _judge(self, chosen: np.ndarray) -> dict:
        """The paper's success and localization at 2% and 5%, and the path figures.  # (E, N, 3)"""
        s, figures = self.scenes, {}
        for tol in (0.02, 0.05):
            outcomes = [
                evaluate_plan(scene_world(s, i), path, s["start"][i], s["goal"][i], tol)
                for i, path in enumerate(chosen)
            ]
            figures[f"success_{round(tol * 100)}pct"] = float(np.mean([o.success for o in outcomes]))
            figures[f"loc_{round(tol * 100)}pct"] = float(np.mean([o.localized for o in outcomes]))
        figures["collision_free"] = float(np.mean([o.collision_free for o in outcomes]))
        figures["reaches_goal"] = float(np.mean([o.reaches_goal for o in outcomes]))
        ratio = path_length(chosen) / np.maximum(path_length(s["path"]), 1e-9)
        figures["length_ratio_median"] = float(np.median(ratio))
        return figures
