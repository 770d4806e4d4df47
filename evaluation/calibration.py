"""Is `confidence` calibrated? Confidence bins against the fraction of answers that are right.

The localizer answers held-out scenes of each family with the server's default rule (the
posterior, diffnav.diffusion.posterior); each answer's confidence (its heaviest mode's weight)
is binned, and each bin's fraction within 2% of the truth is its accuracy. A calibrated
confidence lies on the diagonal; the contract asks that answers with confidence >= 0.9 be
right at least 95% of the time.
"""

import numpy as np

from diffnav.metrics import localization_ok

BINS = np.linspace(0.0, 1.0, 11)  # ten bins of confidence
HIGH = 0.9  # the contract's "confident" answers
TOLERANCE = 0.02
REAL_MAPS_ROW = "real maps (raster)"  # the real-maps part's answers (diffnav_eval.raster_real_maps)


def reliability(confidence: np.ndarray, right: np.ndarray) -> dict:
    """Per bin: count, mean confidence and fraction right; and the confident answers' figures."""
    confidence, right = np.asarray(confidence, dtype=np.float64), np.asarray(right, dtype=bool)
    index = np.clip(np.digitize(confidence, BINS) - 1, 0, len(BINS) - 2)  # (A,) the bin of each answer
    bins = []
    for b in range(len(BINS) - 1):
        mine = index == b
        bins.append(
            {
                "lo": float(BINS[b]),
                "hi": float(BINS[b + 1]),
                "count": int(mine.sum()),
                "confidence": float(confidence[mine].mean()) if mine.any() else None,
                "right": float(right[mine].mean()) if mine.any() else None,
            }
        )
    high = confidence >= HIGH
    return {
        "answers": len(confidence),
        "right": float(right.mean()),
        "share_high": float(high.mean()),
        "right_high": float(right[high].mean()) if high.any() else None,
        "bins": bins,
    }


def run_calibration(localizer, tests: dict, rng: np.random.Generator, steps: int, num_samples: int, batch=16):
    """{family: reliability} of the default rule's localization on each family's scenes.

    tests: {family: diffnav_eval.testsets.LocalizationScenes}.
    """
    out = {}
    for kind, sc in tests.items():
        confidence, right = [], []
        for lo in range(0, len(sc.poses), batch):
            drawn = localizer.sample(
                sc.occupancy[lo : lo + batch], sc.scans[lo : lo + batch], num_samples, steps, rng
            )
            for choice, truth in zip(drawn.choices["posterior"], sc.poses[lo : lo + batch], strict=True):
                confidence.append(choice.modes.confidence)
                right.append(bool(localization_ok(choice.start, truth, TOLERANCE)))
        out[kind] = reliability(np.array(confidence), np.array(right))
    return out
