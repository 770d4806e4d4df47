"""The posterior rule and pose modes: what a robot can trust in the diffusion model's samples.

The model's samples are draws from its own estimate q(pose | map, scan). The LIDAR measurement
model (diffnav.scan_model) is a second, independent opinion: likelihood L = exp(-cost / T).
The answer is judged on their product, p ~ q * L:

- every usable sample gets the importance weight w = L / sum(L) (it was drawn from q, so
  p / q = L up to a constant);
- the samples are clustered on SE(2) (heading on the circle) into at most MAX_MODES modes,
  each led by its sample of largest q * L, with q the KDE density of the sample cloud
  (diffnav.diffusion.selection.kde_select), and its spread the weighted standard deviation
  per axis;
- each mode's leader is refined on the likelihood field (all modes at once,
  diffnav.scan_model.ScanModel.refine_many) to the mode's peak, sub-pixel; modes on one peak
  merge; a mode's weight is its sample count, softened (SHARE_POWER), times the likelihood at
  its peak (`peak_weighted`), heaviest first;
- the posterior pick is the heaviest mode's peak, and its sample the mode's nearest to it.

`confidence` is the heaviest mode's weight. Clustering is leader clustering in descending
weight: each mode is centred on a posterior peak, and the few passes (one per mode) stay
vectorized, so 512 samples cluster in well under a millisecond (scipy's hierarchical
clustering builds all 130k pair distances and a dendrogram for the same answer).
"""

from dataclasses import dataclass

import numpy as np

from diffnav.diffusion.selection import KDE_BANDWIDTH_HEADING, KDE_BANDWIDTH_XY, kde_select
from diffnav.scan_model import ScanModel, ScanPoints
from diffnav.se2 import wrap_angle

RULES = ("posterior", "kde", "scan")  # the selection rules, as named in the API; the first is the default

MAX_MODES = 8  # the contract's bound on `modes`
# Samples within this many KDE bandwidths of a mode's leader (in x, y, cos, sin scaled by the
# bandwidths) belong to it: 2 bandwidths = twice the 2% success tolerance on each axis.
MODE_RADIUS = 2.0
# Peaks within this many bandwidths (6% of the map in position) are one hypothesis and merge:
# a true pose's samples refine to its basin and to a local one 2.7 pixels off (a corridor's end
# rays landing behind the thin end wall, cost 1.3), which must not split the pose's weight.
PEAK_MERGE_RADIUS = 3.0
# Scan cost (in missed rays) per e-fold of likelihood, and the power of a mode's sample count in
# its weight. The model's samples split unevenly between equally good poses (two identical rooms:
# 31 : 14 samples; three rooms up to 5 : 1), so the count enters softened. Both chosen on
# held-out seed-11 scenes (192 a family, not the report's) and 5 draws of the symmetric scenes,
# modes on one peak merged: (power, T) = (1, 6) / (0.5, 5) / (0.3, 5) gave two rooms' weaker
# true mode >= 0.21 / 0.33 / 0.39, confidence >= 0.9 on floors 98 / 97.5 / 97.5% right at 52 /
# 62 / 62% of answers, circles 100% right at 82 / 77 / 70% (docs/notes/2026-12-18-session9.md).
SCAN_TEMPERATURE = 5.0
SHARE_POWER = 0.3
FREE_CHECKS = 32  # samples whose scan cost includes the free-space checks (the best 32 by endpoints)


@dataclass
class Modes:
    """Pose hypotheses supported by the samples, heaviest first."""

    poses: np.ndarray  # (K, 3) weighted mean of each mode's samples (heading: circular mean)
    weights: np.ndarray  # (K,) posterior mass, sums to 1
    spreads: np.ndarray  # (K, 3) weighted standard deviation per axis (heading: of the wrapped offsets)
    members: np.ndarray  # (S,) index of each sample's mode, -1 outside every mode kept (or unusable)

    @property
    def confidence(self) -> float:
        return float(self.weights[0])

    def best(self, score: np.ndarray, k: int = 0) -> int:
        """Index of mode k's sample of highest score.  # (S,) -> int; ties: the lowest index"""
        return int(self.leaders(score)[k])

    def leaders(self, score: np.ndarray) -> np.ndarray:
        """Each mode's sample of highest score, all modes in one sort.  # (S,) -> (K,)

        Ties (and a mode whose scores are all NaN or -inf) go to the lowest index."""
        score = np.where(np.isnan(score), -np.inf, np.asarray(score, dtype=np.float64))  # NaN: no score
        order = np.lexsort((np.arange(len(score)), -score, self.members))  # by mode, best first
        ranked = self.members[order]
        firsts = order[np.flatnonzero(np.diff(ranked, prepend=ranked[0] - 1))]  # each mode's first
        return firsts[self.members[firsts] >= 0]


def log_weights(costs: np.ndarray, usable: np.ndarray, temperature: float = SCAN_TEMPERATURE) -> np.ndarray:
    """Log importance weights, normalized: -cost / T over the usable samples, -inf elsewhere.

    # (S,), (S,) -> (S,). With no usable finite sample, every finite one is usable.
    """
    costs = np.asarray(costs, dtype=np.float64)
    finite = np.isfinite(costs)
    if not finite.any():
        raise ValueError("no sample has a finite scan cost")
    pool = usable & finite if (usable & finite).any() else finite
    logw = np.where(pool, -np.where(finite, costs, 0.0) / temperature, -np.inf)
    peak = logw.max()
    return logw - (peak + np.log(np.exp(logw - peak).sum()))


def _features(poses: np.ndarray) -> np.ndarray:
    """Poses scaled by the KDE bandwidths: x, y, cos phi, sin phi.  # (S, 3) -> (S, 4)"""
    safe = np.where(np.isfinite(poses), poses, 0.0)
    return np.stack(
        [
            safe[:, 0] / KDE_BANDWIDTH_XY,
            safe[:, 1] / KDE_BANDWIDTH_XY,
            np.cos(safe[:, 2]) / KDE_BANDWIDTH_HEADING,
            np.sin(safe[:, 2]) / KDE_BANDWIDTH_HEADING,
        ],
        axis=1,
    )


def find_modes(
    poses: np.ndarray,
    logw: np.ndarray,
    lead: np.ndarray | None = None,
    max_modes: int = MAX_MODES,
    radius: float = MODE_RADIUS,
) -> Modes:
    """Leader clustering of the weighted samples.  # (S, 3), (S,) log weights (-inf: excluded)

    The unassigned sample of highest `lead` score (default: its weight; the posterior rule
    leads with the posterior density, so modes centre on peaks, not on lone heavy samples)
    leads a mode that takes every unassigned sample within `radius`; then the next, up to
    max_modes. Samples left over are in no mode.
    """
    poses = np.asarray(poses, dtype=np.float64)
    logw = np.asarray(logw, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3 or logw.shape != (len(poses),):
        raise ValueError(f"poses (S, 3) and weights (S,) expected, got {poses.shape} and {logw.shape}")
    if not np.isfinite(logw).any():
        raise ValueError("no sample has a finite weight")
    features = _features(poses)
    members = np.full(len(poses), -1, dtype=np.int64)
    remaining = np.isfinite(logw)
    lead = logw if lead is None else np.where(np.isnan(lead), -np.inf, lead)
    for k in range(max_modes):
        if not remaining.any():
            break
        leader = int(np.argmax(np.where(remaining, lead, -np.inf)))
        near = ((features - features[leader]) ** 2).sum(axis=1) <= radius**2
        members[remaining & near] = k
        remaining &= ~near
    count = members.max() + 1
    w = np.exp(logw - logw.max())  # (S,) unnormalized; exp(-inf) = 0 for excluded samples
    out_poses, weights, spreads = np.zeros((count, 3)), np.zeros(count), np.zeros((count, 3))
    for k in range(count):
        mine = members == k
        wk, pk = w[mine], poses[mine]
        weights[k] = wk.sum()
        share = wk / weights[k] if weights[k] > 0 else np.full(len(wk), 1.0 / len(wk))  # (m,) underflow
        mean_xy = share @ pk[:, :2]
        heading = np.arctan2(share @ np.sin(pk[:, 2]), share @ np.cos(pk[:, 2]))
        offsets = np.column_stack([pk[:, :2] - mean_xy, wrap_angle(pk[:, 2] - heading)])  # (m, 3)
        out_poses[k] = [*mean_xy, heading]
        spreads[k] = np.sqrt(share @ offsets**2)
    return _heaviest_first(out_poses, weights, spreads, members)


def _heaviest_first(poses, mass, spreads, members) -> Modes:
    """Modes sorted by mass, normalized, each sample's mode index renumbered to match.

    # (K, 3), (K,), (K, 3), (S,) -> Modes"""
    order = np.argsort(-mass, kind="stable")
    rank = np.empty(len(mass), dtype=np.int64)
    rank[order] = np.arange(len(mass))
    members = np.where(members >= 0, rank[np.maximum(members, 0)], -1)
    return Modes(poses[order], mass[order] / mass.sum(), spreads[order], members)


@dataclass
class Choice:
    """What a rule makes of one request's samples."""

    index: int  # the chosen sample (its start lies in modes[0])
    start: np.ndarray  # (3,) the answer's start pose: the chosen sample's, refined by "posterior"
    density: np.ndarray  # (S,) KDE density of every sample's start
    score: np.ndarray  # (S,) what the rule ranks samples by within a mode (higher is better)
    modes: Modes


def choose(
    rule: str,
    starts: np.ndarray,
    usable: np.ndarray,
    scan_model: ScanModel,
    points: ScanPoints,
    log_prior: np.ndarray | None = None,
) -> Choice:
    """One rule's answer among the samples' start poses.  # (S, 3), (S,) bool

    `log_prior` (S,), when given, multiplies a prior into the weights (a session's motion prior).

    - "posterior": modes led by the samples of largest KDE density times likelihood, weighed
      at their peaks (`peak_weighted`); the heaviest mode's peak.
    - "scan": the same modes; in the heaviest, the sample the scan fits best.
    - "kde" (the paper's): modes weighted by the samples alone; in the heaviest, the densest.
    """
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    _, density = kde_select(starts, usable)
    if rule == "kde":  # the samples alone: every finite one weighs the same
        costs = np.where(np.isfinite(starts).all(axis=1), 0.0, np.inf)  # (S,)
    else:
        costs = scan_model.cost(starts, points, free_for=FREE_CHECKS)  # (S,)
    logw = log_weights(costs, usable, temperature=np.inf if rule == "kde" else SCAN_TEMPERATURE)
    if log_prior is not None:
        logw = logw + log_prior
    with np.errstate(divide="ignore"):
        log_density = np.log(density)
    posterior = log_density + logw  # (S,) up to a constant; log_density alone for "kde"
    modes = find_modes(starts, logw, lead=posterior)
    if rule == "kde":
        index = modes.best(posterior)
        return Choice(index, np.asarray(starts[index], dtype=np.float64), density, posterior, modes)
    prior_mass = np.ones(len(starts)) if log_prior is None else np.exp(log_prior - np.max(log_prior))
    modes = peak_weighted(modes, starts, posterior, prior_mass, scan_model, points, SCAN_TEMPERATURE)
    if rule == "scan":
        index = modes.best(-costs)
        return Choice(index, np.asarray(starts[index], dtype=np.float64), density, -costs, modes)
    return Choice(nearest_member(modes, starts), modes.poses[0].copy(), density, posterior, modes)


def nearest_member(modes: Modes, starts: np.ndarray, k: int = 0) -> int:
    """Mode k's sample nearest its pose (in KDE bandwidths): the sample whose path, re-anchored on
    the mode's peak, bends least. The peak may lie up to ScanModelConfig.peak_reach from the
    sample it was refined from, and a plan whose chosen sample starts farther from the answer's
    start than a refinement moves one draws its paths again (the engine).  # (S, 3) -> int"""
    mine = np.flatnonzero(modes.members == k)  # (m,)
    offsets = _features(np.asarray(starts, np.float64)[mine]) - _features(modes.poses[k : k + 1])  # (m, 4)
    gap = (offsets**2).sum(axis=1)
    return int(mine[np.argmin(gap)])


def peak_weighted(modes: Modes, starts, score, prior_mass, scan_model, points, temperature: float) -> Modes:
    """The modes placed at their peaks and weighed there.

    Each mode's best sample by `score` is refined on the likelihood field (all at once,
    ScanModel.refine_many): the refined pose is the mode's peak and its pose. Modes whose peaks
    coincide (within PEAK_MERGE_RADIUS) are one hypothesis and are merged. A mode's weight is its
    sample count to the power SHARE_POWER, times their mean prior (in sessions, the motion
    prior), times the likelihood at its peak: the model's mass there times the scan's fit.
    The importance sum over the samples (find_modes' weights) depends on how near the luckiest
    samples fell to the exact pose: on a square room of four equal poses it gave one of them
    0.06 (samples 15%), peak weights give 0.2-0.3 each.
    # (S, 3), (S,), (S,) -> Modes
    """
    count = len(modes.weights)
    leaders = modes.leaders(score)  # (K,)
    peaks, costs = scan_model.refine_many(
        np.asarray(starts, dtype=np.float64)[leaders], points
    )  # (K, 3), (K,)
    into = _coincident(peaks, costs)  # (K,) the mode each one merges into (itself when kept)
    kept = np.flatnonzero(into == np.arange(count))  # (K',)
    inside = modes.members >= 0
    merged_into = into[modes.members[inside]]  # (S',) the merged mode of each sample in a mode
    count_k = np.bincount(merged_into, minlength=count)[kept]  # (K',) samples in each merged mode
    prior_k = np.bincount(merged_into, prior_mass[inside], minlength=count)[kept] / count_k  # mean prior
    fit = np.exp(-(costs[kept] - costs.min()) / temperature)  # (K',)
    mass = count_k**SHARE_POWER * prior_k * fit
    if not mass.sum() > 0.0:  # every member's prior underflowed: the peaks' fits alone
        mass = fit
    rank = np.full(count, -1, dtype=np.int64)
    rank[kept] = np.arange(len(kept))
    members = np.where(modes.members >= 0, rank[into[np.maximum(modes.members, 0)]], -1)
    spreads = np.array([_pooled_spread(modes, into == k, peaks[k]) for k in kept])  # (K', 3)
    return _heaviest_first(peaks[kept], mass, spreads, members)


def _coincident(peaks: np.ndarray, costs: np.ndarray, radius: float = PEAK_MERGE_RADIUS) -> np.ndarray:
    """For each peak, the best-fitting peak within `radius` of it (itself when none fits better).

    Leaders of two modes often refine onto the same pose: the samples of one true pose fell
    into several clusters. # (K, 3), (K,) -> (K,) indices into peaks"""
    features = _features(peaks)
    into = np.arange(len(peaks))
    for k in np.argsort(costs, kind="stable"):  # best fit first: it absorbs the rest
        if into[k] != k:
            continue
        near = (((features - features[k]) ** 2).sum(axis=1) <= radius**2) & (into == np.arange(len(peaks)))
        into[near] = k
    return into


def _pooled_spread(modes: Modes, merged: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Standard deviation per axis of the union of the `merged` modes about `centre`.

    # (K,) bool, (3,) -> (3,). The mixture rule: each part's variance plus its offset squared,
    weighted by the parts' mass."""
    mass = modes.weights[merged]  # (m,)
    mass = mass / mass.sum() if mass.sum() > 0.0 else np.full(len(mass), 1.0 / len(mass))  # underflow
    offsets = modes.poses[merged] - centre  # (m, 3)
    offsets[:, 2] = wrap_angle(offsets[:, 2])
    return np.sqrt(mass @ (modes.spreads[merged] ** 2 + offsets**2))
