"""Where the robot is, before a path is drawn from it: the localizer stage of plans.

The joint model draws start and path together, and its rule chooses among the samples whose
whole path is usable. Where its path part is weak (worlds it never trained on: floor plans,
real maps) the usable samples' starts are often wrong while the localizer's are right (32
held-out floor plans: the joint plan's start within 5% of the map side 22% of the time, its
64 samples hold such a start 59%; the default localizer's 512 x 10 answer 94%). So a plan
whose start the scan does not fit (cost above `track_cost`) asks the default localizer; when
the scan fits the localizer's answer better, the joint model draws its paths *from that
start* (diffnav.diffusion.sample's `start`, imputation) and the answer's modes are the
localizer's. Plans whose start fits, and the "kde" rule (the paper's protocol), are untouched.

On real maps the posted-map stage (diffnav_server.engine.answers.NativeScan) searches the whole
map itself, so the localizer stage stays out; but its answer may lie meters from the sample
whose slot it takes, and that sample's path re-anchored there would be bent out of shape: a
start farther than OFF_PATH from its path's own start gets paths drawn from it the same way.
"""

from dataclasses import dataclass, replace

import numpy as np

from diffnav.constants import CELL
from diffnav.diffusion import shortest_agreeing, usable_paths
from diffnav.diffusion.posterior import Choice

LOCALIZER_SAMPLES = 512  # of the localizer stage (floor plans: 94% within 5% at 512, 69% at 64)
LOCALIZER_STEPS = 10  # the localize default of the contract
MODE_PATH_SAMPLES = 16  # paths drawn per further mode, when a plan's start came from the localizer
OFF_PATH = 2 * CELL  # normalized: a start this far from its sample's path start gets paths of its own
REAL_MAP_PATHS = 16  # ... on a real map, this many (the posted grid's repair finishes the path)


@dataclass
class Drawn:
    """A plan's candidate paths and the choice of its start."""

    paths: np.ndarray  # (B, N, 3) normalized
    usable: np.ndarray  # (B,) bool: collision-free on the raster, no jump
    choice: Choice  # over these paths' starts, or (from_start) the localizer's, re-indexed here
    from_start: bool = False  # the paths were drawn from the localizer's start


def first_usable(paths: np.ndarray, usable: np.ndarray) -> int:
    """The shortest usable path of paths that share their start (any, when none is usable)."""
    index = int(np.argmax(usable)) if usable.any() else 0
    return shortest_agreeing(paths, usable, index)


class Starts:
    """The engine's localizer stage (one per engine)."""

    def __init__(self, engine):
        self.engine = engine  # its registry, maps, sampler and answers

    def cost(self, enc, scan_n, start) -> float:
        """The scan's cost at one normalized start on the raster (missed rays)."""
        answers = self.engine.answers
        start = np.asarray(start, dtype=np.float64)[None]
        return float(answers.scan_model(enc).cost(start, answers.scan_points(scan_n))[0])

    def localized(
        self, m, map_ref, scan, enc, scan_n, choice, rule, prior, native, rng, always=False
    ) -> Choice | None:
        """The default localizer's choice when the scan fits the joint model's start poorly and
        the localizer's better; or, `always` (a session's plans), whenever the scan fits the
        localizer's answer; else None. `prior(starts, usable)`: a session's motion prior.

        A session's start modes are the hypotheses it tracks and judges arrival on: the joint
        model's 64 samples often hold one room of two identical ones (weight 0.96-0.99), the
        localizer's 512 both (0.4-0.5 each)."""
        eng = self.engine
        if rule == "kde" or native is not None:  # real maps: the posted-map search has seen the whole map
            return None
        joint_cost = self.cost(enc, scan_n, choice.start)
        if joint_cost <= eng.limits.track_cost and not always:
            return None
        lm = eng.registry.default("localizer")
        if lm is None or lm.manifest.num_rays != m.manifest.num_rays:
            return None
        _, _, lenc, lscan_n = eng._prepare(lm, map_ref, scan)
        starts, usable = eng._start_samples(lm, lenc, lscan_n, LOCALIZER_SAMPLES, LOCALIZER_STEPS, rng)
        log_prior = None if prior is None else prior(starts, usable)
        located = eng.answers.choose(lenc, starts, usable, lscan_n, rule, log_prior)
        located_cost = self.cost(lenc, lscan_n, located.start)
        if located_cost < joint_cost or (always and located_cost <= eng.limits.track_cost):
            return located
        return None

    @staticmethod
    def off_its_path(paths: np.ndarray, choice: Choice) -> bool:
        """Whether the chosen start lies farther from its sample's path start than a refinement
        moves one (2 model pixels): then re-anchoring that path would bend it, and paths are
        drawn from the start instead.  # (B, N, 3)"""
        offset = np.hypot(*(paths[choice.index, 0, :2] - choice.start[:2]))
        return bool(offset > OFF_PATH)

    def paths_from(
        self, m, enc, scan_n, goal_n, start, num_samples, steps, rng
    ) -> tuple[np.ndarray, np.ndarray]:
        """The joint model's paths from a known start, and which are usable.  # (B, N, 3), (B,)"""
        eng = self.engine
        cond = eng._cond(m, scan_n, goal_n, num_samples)
        paths = eng._sample(m, enc, cond, num_samples, steps, rng, start=start)
        return paths, usable_paths(paths, enc.raster)

    def path_from(self, m, enc, scan_n, goal_n, start, num_samples, steps, rng) -> np.ndarray:
        """The shortest usable of `num_samples` paths drawn from a known start.  # (N, 3) float64"""
        paths, usable = self.paths_from(m, enc, scan_n, goal_n, start, num_samples, steps, rng)
        return paths[first_usable(paths, usable)].astype(np.float64)

    def drawn_from(self, m, enc, scan_n, goal_n, located: Choice, num_samples, steps, rng) -> Drawn:
        """Paths from the localizer's start, the choice re-indexed onto them (all in its mode 0)."""
        paths, usable = self.paths_from(m, enc, scan_n, goal_n, located.start, num_samples, steps, rng)
        count = len(paths)
        choice = Choice(
            first_usable(paths, usable),
            located.start,
            np.ones(count),
            np.zeros(count),
            replace(located.modes, members=np.zeros(count, dtype=np.int64)),
        )
        return Drawn(paths, usable, choice, from_start=True)

    def mode_path(self, m, enc, scan_n, goal_n, drawn: Drawn, k: int, steps, rng) -> np.ndarray:
        """Mode k's path: from the joint samples of that mode, or (drawn from the localizer's
        start) drawn from the mode's own pose.  # (N, 3) normalized"""
        answers = self.engine.answers
        if not drawn.from_start or k == 0:
            return answers.mode_path(drawn.paths, drawn.usable, drawn.choice, k)
        pose = drawn.choice.modes.poses[k]
        return self.path_from(m, enc, scan_n, goal_n, pose, MODE_PATH_SAMPLES, steps, rng)
