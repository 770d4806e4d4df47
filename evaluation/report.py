"""reports/README.md from the evaluation's results: tables beside the paper, pictures, and a plain
summary of where diffusion wins and where it loses against the classical baseline."""

from pathlib import Path

from diffnav_eval import report_tables as tables
from diffnav_eval.closed_loop import ClosedLoopConfig
from diffnav_eval.report_tables import NAMES, ms, pct
from diffnav_eval.table1 import TOLERANCES
from diffnav_export.manifest import SamplerDefaults

from diffnav.diffusion.posterior import RULES

SCAN_RULE = (
    "Three rules choose one answer from the same samples. The posterior rule (the server's default) "
    "weighs each usable sample by the LIDAR scan's likelihood under the measurement model of "
    "diffnav.scan_model (likelihood field of the ray endpoints plus free-space checks along each ray), "
    "clusters the samples on SE(2) into pose modes, takes the heaviest mode's sample of largest KDE "
    "density times likelihood and refines it on the likelihood field (diffnav.diffusion.posterior). "
    "The scan rule takes the heaviest mode's sample the scan fits best; KDE (the paper's protocol) the "
    "densest sample. For plans, every rule considers only usable samples (collision-free on the raster, "
    "no jump between consecutive poses) and returns the shortest usable path that starts within 1% of "
    "the chosen start, as the server does."
)


def _verdict(ours: float, theirs: float, margin: float = 0.02) -> str:
    if ours > theirs + margin:
        return "**diffusion wins**"
    if ours < theirs - margin:
        return "**diffusion loses**"
    return "a tie"


def summary(results: dict) -> list[str]:
    """Plain statements, each with its numbers, of where diffusion beats the baseline and where not."""
    lines = []
    t1 = results.get("table1")
    if t1:
        for kind, fam in t1.items():
            middle = len(fam["steps"]) // 2
            rows = {rule: fam["diffusion"][rule][middle] for rule in RULES}
            c = fam["classical"]
            for tol in TOLERANCES:
                base = c[f"success_{tol}"]
                ours = [f"{pct(r[f'success_{tol}'], '%')} with {NAMES[rule]}" for rule, r in rows.items()]
                verdicts = [_verdict(r[f"success_{tol}"], base) for r in rows.values()]
                lines.append(
                    f"Joint localization + planning, {kind}, {round(100 * tol)}% tolerance, "
                    f"N_iter={fam['steps'][middle]}: diffusion {' / '.join(ours)} vs classical "
                    f"{pct(base, '%')} — {' / '.join(verdicts)}."
                )
            classical_s = c["localize_s"] + c["plan_s"]
            ours = " / ".join(f"{ms(r['seconds_per_scene'])} with {NAMES[rule]}" for rule, r in rows.items())
            faster = " / ".join(
                "**diffusion wins**" if r["seconds_per_scene"] < classical_s else "**diffusion loses**"
                for r in rows.values()
            )
            lines.append(
                f"Latency, {kind}: diffusion {ours} per scene (64 samples, batched evaluation) vs classical "
                f"{ms(classical_s)} ({ms(c['localize_s'])} scan matching + {ms(c['plan_s'])} expert) — "
                f"{faster}."
            )
    amb = results.get("ambiguity")
    if amb:
        multi = [r for r in amb if r["modes"] > 1]
        ours = sum(r["diffusion"]["fraction_modes_hit"] for r in multi) / max(len(multi), 1)
        base = sum(r["classical_best"]["fraction_modes_hit"] for r in multi) / max(len(multi), 1)
        lines.append(
            f"Ambiguous maps: diffusion samples cover {pct(ours, '%')} of the true modes on average vs "
            f"{pct(base, '%')} for the classical answer (one pose) — {_verdict(ours, base)}; the matcher's "
            "near-optimal candidate list can enumerate modes too, but gives no probabilities. The single "
            "pick lies on a true mode in "
            + ", ".join(
                f"{sum(r[f'{rule}_pick_mode'] is not None for r in amb)}/{len(amb)} scenes with {NAMES[rule]}"
                for rule in RULES
            )
            + "."
        )
    cal = results.get("calibration")
    if cal:
        lines.append(
            "Confidence >= 0.9 (default rule): "
            + ", ".join(
                f"{kind} {pct(r['share_high'], '%')} of answers, {pct(r['right_high'], '%')} of them right"
                for kind, r in cal.items()
            )
            + " (the contract: >= 95% right)."
        )
    robots = results.get("robots")
    if robots:
        lines.append(
            "Robots driving sessions, success by speed (cells per replan): "
            + "; ".join(
                f"{kind} "
                + ", ".join(f"{pct(s['success'], '%')} at {speed}" for speed, s in by_speed.items())
                for kind, by_speed in robots.items()
            )
            + "."
        )
    real = results.get("real_maps")
    if real and "diffusion_kde_loc_0.05" in real[0]:
        ours = {rule: sum(r[f"diffusion_{rule}_loc_0.05"] for r in real) / len(real) for rule in RULES}
        base = sum(r["classical_loc_0.05"] for r in real) / len(real)
        lines.append(
            "Real nav2 maps, localization within 5%: diffusion "
            + " / ".join(f"{pct(v, '%')} with {NAMES[rule]}" for rule, v in ours.items())
            + f" vs classical {pct(base, '%')} (mean over {len(real)} maps) — "
            + " / ".join(_verdict(v, base) for v in ours.values())
            + "."
        )
    return lines


def _section(title: str, prose: str, body: list[str], figure: str | None, alt: str) -> list[str]:
    """One report section: its heading, a paragraph, its tables, and its figure when one was drawn."""
    return ["", f"## {title}", "", prose, "", *body, "", f"![{alt}]({figure})" if figure else ""]


def _samplers(samplers: dict) -> str:
    """One sentence per model: its deterministic solver, and its stochastic one from how many steps."""
    parts = []
    for ref, recorded in samplers.items():
        s = SamplerDefaults.from_dict(recorded)
        saved = int(s.heun) + int(s.heun and s.lower_order_final) + int(s.stop_at_sigma_min)  # below 2N or N
        calls = ("2N" if s.heun else "N") + (f" - {saved}" if saved else "")
        solver = "Heun" if s.heun else "Euler"
        if s.heun and s.lower_order_final:
            solver += " with an Euler last step"
        if s.stop_at_sigma_min:
            solver += ", ending at sigma_min without the last call"
        solver += f" ({calls} denoiser calls for N steps)"
        text = f"{ref}: {solver}"
        stochastic = s.solver_for(s.stochastic_min_steps)
        if stochastic.method == "dpmpp_2m_sde":
            text += (
                f" in runs of fewer than {s.stochastic_min_steps} steps, DPM-Solver++(2M) SDE (eta = "
                f"{stochastic.eta:g}, N calls) from {s.stochastic_min_steps} steps"
            )
        elif stochastic.churn is not None:
            text += (
                f", EDM churn S_churn = {s.churn:g} at sigma >= {s.churn_sigma_min:g} in runs of "
                f"{s.stochastic_min_steps} steps or more (deterministic below)"
            )
        parts.append(text)
    return "Samplers: " + "; ".join(parts) + "."


def write_report(out_dir: Path, results: dict) -> Path:
    """Render README.md in out_dir (the PNGs named in results["figures"] are already there)."""
    meta, figs = results["meta"], results.get("figures", {})
    md = [
        "# diffnav evaluation report",
        "",
        f"Regenerate with `{meta['command']}`. Models: {', '.join(meta['models']) or 'none'}. "
        f"Machine: {meta['machine']}. Generated {meta['date']} in {meta['seconds']:.0f} s. "
        f"Scenes per family: {meta['scenes']}; samples per scene: {meta['samples']}. "
        + (_samplers(meta["samplers"]) if meta.get("samplers") else ""),
        "",
        "Every success figure uses `diffnav.metrics` (the paper's rules: localization within the tolerance"
        " per axis, |dx|, |dy| <= tol x map width and |dphi| <= tol x 2 pi; paths well formed, reaching "
        "the goal, intruding at most half a pixel into the exact obstacles). The classical baseline runs "
        "on the same scenes with the same rules (see the last section).",
        "",
        SCAN_RULE + " The rules choose from the very same samples wherever the evaluation picks one.",
        "",
        "## Where diffusion wins and where it loses",
        "",
    ]
    md += [f"- {line}" for line in summary(results)] or ["- (no section ran)"]
    md += [f"- Note: {n}" for n in results.get("notes", [])]
    if results.get("table1"):
        md += _section(
            "Table I: joint localization and planning (held-out synthetic scenes)",
            "Success (%) of the posterior rule's pick (the server's default), of the KDE pick (the "
            "paper's protocol, its figure in parentheses) and of the scan rule's pick, all of the same "
            "64 samples (no extra sampling).",
            [
                *tables.table1(results["table1"]),
                "",
                "Why plans fail (2% tolerance, counts; a plan can fail several ways):",
                "",
                *tables.failures(results["table1"]),
            ],
            figs.get("table1"),
            "Table I scenes",
        )
    if results.get("curves"):
        md += _section(
            "Fig. 6: localization error against denoising steps",
            "Position error of every raw sample and of each rule's pick (posterior, KDE, scan; 64 samples "
            "per scene; within 2%/5% of raw samples is the fraction of all samples); the paper reports over "
            "88% of circle scenes within 2% with KDE selection, and no loss from 100 down to 10 steps. "
            "Time per scene includes sampling and that rule's selection.",
            tables.curves(results["curves"]),
            figs.get("curves"),
            "localization curves",
        )
    if results.get("ambiguity"):
        md += _section(
            "Ambiguity: symmetric hand-built maps",
            "The scan is identical at every true mode (checked by ray casting in tests/eval). A mode is hit "
            "when a sample lies within the 5% tolerance of it. The pick columns say which true mode (1 = "
            "the pose the scan was cast from) each selection rule's single answer lies on. Circles mark "
            "the true modes, green arrows the diffusion samples, the purple arrow the classical answer; "
            "below, the sampled headings. The last column: for each true mode, the weight of the "
            "posterior modes on it and, in parentheses, the share of samples on it (the contract asks "
            "every true pose to lie in a mode of weight >= 0.5 / k for k true poses).",
            tables.ambiguity(results["ambiguity"]),
            figs.get("ambiguity"),
            "ambiguity",
        )
    if results.get("calibration"):
        md += _section(
            "Calibration: is confidence a probability?",
            "The default rule's localization of held-out scenes (the localizer, its default steps, 64 "
            "samples): each answer's confidence (its heaviest mode's weight) against whether it is within "
            "2%. The contract asks answers with confidence >= 0.9 to be right at least 95% of the time; "
            "the scan likelihood's temperature (diffnav.diffusion.posterior.SCAN_TEMPERATURE) was chosen "
            "on other scenes (seed 11 of the held-out draw) for that. Numbers beside the points: answers "
            "per bin. The real nav2 maps' row holds the answers of the real-maps section below (the "
            "64 x 64 raster protocol, within 2% of the map's side).",
            tables.calibration(results["calibration"]),
            figs.get("calibration"),
            "reliability diagram",
        )
    if results.get("closed_loop"):
        c = ClosedLoopConfig(max_frames=meta["closed_loop_frames"], num_samples=meta["samples"])
        md += _section(
            "Closed loop with warm-started replanning",
            f"System dx = u dt + S dB_t, S = diag({c.sigma_xy2}, {c.sigma_xy2}, {c.sigma_phi2}) as the "
            "paper writes it (S multiplies the Brownian motion). The paper gives neither time step "
            "nor speed; ours: a control step lasts dt = 1/31, the per-step noise std is S sqrt(dt) "
            "(0.018 in x, y; 0.009 rad), and u is the finite difference of the plan's first two poses "
            f"(map frame) at a constant speed of {c.speed} (a step of {c.speed * c.dt:.3f}, one pixel, "
            "along the plan, stopping at its end). Frame 1: full diffusion "
            f"({c.num_samples} samples, N_iter={c.first_steps}, collision rejection, then the KDE's or the "
            "scan rule's pick; both rules pick from the same first-frame samples and each drives its own "
            "robot, all runs in lockstep); later frames: the "
            "rest of the previous path from where the robot got to, noised to the bundle's replan sigma, "
            f"{c.replan_steps} denoising step on 1 sample, map encodings reused. Success: within "
            f"{round(100 * c.goal_tolerance)}% of the goal per axis within {c.max_frames} steps, the true "
            "trajectory never intruding more than half a pixel; the rate is among runs whose first-frame "
            f"localization was within {round(100 * c.localization_tolerance)}%.",
            tables.closed_loop(results["closed_loop"]),
            figs.get("closed_loop"),
            "closed loop",
        )
    if results.get("robots"):
        md += _section(
            "Robots driving their own sessions",
            "Each robot holds a session of the server's engine (diffnav_server.engine, in-process; "
            "diffnav_eval.robot_loop) and follows each returned path with a lookahead: it commands the "
            "motion to the path's point `speed` cells ahead, heading 2 cells further; the executed motion "
            "is the command plus noise (10% of it, and 0.05 cells / 0.016 rad), the reported odometry the "
            "command; each scan is cast on the true raster with range noise. It stops when the session "
            "says arrived (then drives the answer's short path onto the goal), or gives up after 3 x the "
            "expert's length in replans (+30). Success: arrived, truly within 2% of the map side of the "
            "goal, never intruding into an obstacle. 16 robots run at once, so replans group as a fleet's "
            "do; the replan times are the engine's under that load. False arrivals: `arrived` with the "
            "robot truly farther than twice the tolerance.",
            tables.robots(results["robots"]),
            figs.get("robots"),
            "robot runs: true (orange) and estimated (dashed) trajectories",
        )
    if results.get("real_maps"):
        md += _section(
            "Real nav2 maps (map_server path)",
            "Maps loaded as map_server would, max-pooled to the model's 64 x 64 raster; scans cast on "
            "the full-resolution map; poses drawn in known free space with two model pixels of clearance; "
            "plans checked against the full-resolution cells. Tolerances are fractions of the padded "
            "square's side. KDE and scan-rule columns judge two picks of the same samples.",
            tables.real_maps(results["real_maps"]),
            figs.get("real_maps"),
            "real maps",
        )
    md += [
        "",
        "## The classical baseline",
        "",
        "Global localization by correlative scan matching (evaluation/classical.py): a likelihood field "
        "from the raster's Euclidean distance transform (endpoints farther than 2 pixels from an obstacle "
        "cost one missed ray), a free-space penalty for points along each ray that fall in an obstacle, "
        "searched over x, y (half-pixel grid) and 128 headings by best-first branch and bound on min-pooled "
        "cost fields (as Cartographer's matcher), then the best 6 distinct candidates refined by least "
        "squares on the continuous signed distance field. The expert (diffnav.sim.expert: A* + B-spline) "
        "plans from the pose found. It sees the same raster and noisy scan as the model; on synthetic "
        "scenes the expert checks its spline against the true geometry (as in data generation), which "
        "gives it an edge the model lacks.",
    ]
    if (Path(out_dir) / "bench.md").is_file():
        md += ["", "Speed benchmarks: [bench.md](bench.md)."]
    path = Path(out_dir) / "README.md"
    path.write_text("\n".join(md) + "\n")
    return path
