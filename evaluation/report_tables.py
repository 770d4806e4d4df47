"""The evaluation report's markdown tables, one renderer per section, and the cell formats
they share with the summary.

Its own module so that diffnav_eval.report reads as the report itself (its prose, summary and
order of sections) while the column layouts of each results table live here.
"""

import math

from diffnav_eval.localization_curves import METRICS, SOURCES
from diffnav_eval.table1 import PAPER, TOLERANCES

from diffnav.diffusion.posterior import RULES

PAPER_CLOSED_LOOP = {"circles": 0.90, "rects": 0.87, "both": 0.87}
NAMES = {"raw": "raw samples", "posterior": "posterior", "kde": "KDE", "scan": "scan rule"}  # sources, rules


def pct(x: float | None, unit: str = "") -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}{unit}"


def ms(seconds: float) -> str:
    return f"{1000 * seconds:.0f} ms" if seconds >= 0.01 else f"{1000 * seconds:.1f} ms"


def table1(t1: dict) -> list[str]:
    """Success per family and tolerance: each N_iter's KDE figure (the paper's beside it), then the
    scan rule's on the same samples."""
    steps = next(iter(t1.values()))["steps"]
    head = " | ".join(
        f"N_iter={n}: {NAMES[rule]}" + (" (paper)" if rule == "kde" else "") for n in steps for rule in RULES
    )
    out = [f"| family | tolerance | {head} | classical |", "|---" * (len(steps) * len(RULES) + 3) + "|"]
    for kind, fam in t1.items():
        paper = PAPER.get(kind, {})
        for tol in TOLERANCES:
            cells = []
            for i, n in enumerate(steps):
                p = paper.get(tol)
                ref = f" ({p[i]:.1f})" if p is not None and i < len(p) and n == (5, 15, 50)[i] else ""
                cells += [
                    pct(fam["diffusion"][rule][i][f"success_{tol}"]) + (ref if rule == "kde" else "")
                    for rule in RULES
                ]
            classical = pct(fam["classical"][f"success_{tol}"])
            out.append(f"| {kind} | {round(100 * tol)}% | {' | '.join(cells)} | {classical} |")
        lengths = " | ".join(
            pct(fam["diffusion"][rule][i]["length_increase"]) for i in range(len(steps)) for rule in RULES
        )
        paper_len = f" (paper {paper['length']:.1f})" if paper.get("length") is not None else ""
        classical = pct(fam["classical"]["length_increase"])
        out.append(f"| {kind} | length increase vs expert (%){paper_len} | {lengths} | {classical} |")
    return out


def failures(t1: dict) -> list[str]:
    keys = ["no_path", "not_well_formed", "collides", "misses_goal", "not_localized"]
    out = ["| family | method | scenes | " + " | ".join(keys) + " |", "|---" * (len(keys) + 3) + "|"]
    for kind, fam in t1.items():
        methods = [
            (f"diffusion {NAMES[rule]} N_iter={r['steps']}", r)
            for rule in RULES
            for r in fam["diffusion"][rule]
        ]
        for label, row in [*methods, ("classical", fam["classical"])]:
            f = row["failures"]
            out.append(
                f"| {kind} | {label} | {fam['scenes']} | " + " | ".join(str(f[k]) for k in keys) + " |"
            )
    return out


def curves(curves: dict) -> list[str]:
    """One row per family, N_step and estimate (raw samples, each rule's pick), then the classical one."""
    names = {"mse": "MSE", "mae": "MAE", "within_2pct": "within 2%", "within_5pct": "within 5%"}
    out = [
        "| family | N_step | estimate | " + " | ".join(names[m] for m in METRICS) + " | time/scene |",
        "|---" * (len(METRICS) + 4) + "|",
    ]

    def row(kind: str, step, estimate: str, values: dict, seconds: float | None) -> str:
        cells = [f"{values[m]:.4f}" if m in ("mse", "mae") else pct(values[m], "%") for m in METRICS]
        cells.append("–" if seconds is None else ms(seconds))
        return f"| {kind} | {step} | {estimate} | {' | '.join(cells)} |"

    for kind, c in curves.items():
        for i, n in enumerate(c["steps"]):
            for src in SOURCES:
                seconds = c[f"seconds_per_scene_{src}"][i] if src in RULES else None
                out.append(row(kind, n, NAMES[src], {m: c[f"{m}_{src}"][i] for m in METRICS}, seconds))
        k = c["classical"]
        out.append(row(kind, "–", "classical", k, k["seconds_per_scene"]))
    return out


def ambiguity(rows: list[dict]) -> list[str]:
    picks = " | ".join(f"diffusion {NAMES[rule]} pick" for rule in RULES)
    out = [
        "| scene | true modes | diffusion: modes hit | diffusion: samples on a mode "
        f"| {picks} | classical answer: modes hit | classical near-optimal candidates: modes hit "
        "| posterior weight per true mode (share of samples) |",
        "|---" * (7 + len(RULES)) + "|",
    ]
    for r in rows:
        d, b, c = r["diffusion"], r["classical_best"], r["classical_candidates"]
        modes = [r[f"{rule}_pick_mode"] for rule in RULES]
        on = " | ".join("off every mode" if m is None else f"on mode {m + 1}" for m in modes)
        out.append(
            f"| {r['scene']} | {r['modes']} | {d['modes_hit']}/{d['modes']} | "
            f"{pct(d['fraction_samples_on_a_mode'], '%')} | {on} | {b['modes_hit']}/{b['modes']} | "
            f"{c['modes_hit']}/{c['modes']} | "
            + ", ".join(
                f"{w:.2f} ({sh:.2f})" for w, sh in zip(r["mode_weights"], r["mode_shares"], strict=True)
            )
            + " |"
        )
    return out


def calibration(cal: dict) -> list[str]:
    out = [
        "| family | answers | right (within 2%) | confidence >= 0.9: share of answers | ... right |",
        "|---|---|---|---|---|",
    ]
    for kind, r in cal.items():
        out.append(
            f"| {kind} | {r['answers']} | {pct(r['right'], '%')} | {pct(r['share_high'], '%')} | "
            f"{pct(r['right_high'], '%')} |"
        )
    return out


def robots(robots: dict) -> list[str]:
    out = [
        "| family | cells per replan | runs | success | opening localized | success among localized "
        "| collisions | false arrivals | replans | relocalizations | replan p50 / p99 |",
        "|---" * 11 + "|",
    ]
    for kind, by_speed in robots.items():
        for speed, s in by_speed.items():
            out.append(
                f"| {kind} | {speed} | {s['runs']} | {pct(s['success'], '%')} | {s['localized']} | "
                f"{pct(s['success_localized'], '%')} | {s['collided']} | {s['false_arrivals']} | "
                f"{s['replans']} | {s['relocalizations']} | {s['replan_p50_ms']:.1f} / "
                f"{s['replan_p99_ms']:.0f} ms |"
            )
    return out


def closed_loop(cl: dict) -> list[str]:
    out = [
        "| family | first-frame pick | runs | first-frame localized | success among localized (paper) "
        "| success overall | collisions | mean steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for kind, by_rule in cl.items():
        for rule, s in by_rule.items():
            paper = f" ({pct(PAPER_CLOSED_LOOP.get(kind), '%')})" if rule == "kde" else ""
            out.append(
                f"| {kind} | {NAMES[rule]} | {s['runs']} | {s['localized']} | "
                f"{pct(s['success_given_localized'], '%')}{paper} | {pct(s['success_overall'], '%')} | "
                f"{s['collided']} | {s['mean_frames']:.0f} |"
            )
    return out


def real_maps(rows: list[dict]) -> list[str]:
    cols = []
    for tol in (0.02, 0.05):
        cols += [(f"diffusion_{r}_loc_{tol}", f"diffusion {NAMES[r]} loc {round(100 * tol)}%") for r in RULES]
        cols.append((f"classical_loc_{tol}", f"classical loc {round(100 * tol)}%"))
    cols += [(f"diffusion_{r}_plan_success_0.05", f"diffusion {NAMES[r]} plan success (5%)") for r in RULES]
    cols += [(f"diffusion_{r}_plan_collision_free", f"{NAMES[r]} plans collision-free") for r in RULES]
    cols = [(k, n) for k, n in cols if k in rows[0]]
    out = [
        "| map | cells | m per model pixel | poses | " + " | ".join(n for _, n in cols) + " |",
        "|---" * (len(cols) + 4) + "|",
    ]
    for r in rows:
        cells = " | ".join(f"{pct(r[k], '%')}" for k, _ in cols)
        out.append(
            f"| {r['map']} | {r['size']} | {r['meters_per_model_pixel']:.2f} | {r['poses']} | {cells} |"
        )
    return out
