"""The report's pictures (matplotlib, Agg): scenes, sample clouds, heading histograms, curves, traces.

Every function takes plain arrays in the normalized frame and writes one PNG; matplotlib
is imported inside so that importing diffnav_eval stays cheap for the CLI.
"""

from pathlib import Path

import numpy as np

from diffnav.constants import RAY_ANGLES

MAP_COLOR = "#3b6fb6"  # obstacles, as the paper draws them (blue)
SCAN_COLOR = "#d62728"
EXPERT_COLOR = "#ff7f0e"
MODEL_COLOR = "#2ca02c"
CLASSICAL_COLOR = "#9467bd"
SCAN_RULE_COLOR = "#e377c2"  # the scan selection rule's pick
POSTERIOR_COLOR = "#17becf"  # the posterior rule's pick (the server's default)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_map(ax, occ: np.ndarray, title: str = "") -> None:
    """The raster with row 0 at the bottom, in world coordinates [-1, 1]^2."""
    from matplotlib.colors import ListedColormap

    ax.imshow(
        np.asarray(occ, float),
        origin="lower",
        extent=(-1, 1, -1, 1),
        cmap=ListedColormap(["white", MAP_COLOR]),
        vmin=0,
        vmax=1,
        interpolation="nearest",
    )
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)


def draw_scan(ax, pose: np.ndarray, scan: np.ndarray) -> None:
    """Ray endpoints from the true pose (rays without a hit are drawn to the map's edge, faint)."""
    theta = pose[2] + np.asarray(RAY_ANGLES)
    r = np.where(np.isfinite(scan), scan, 3.0)
    ends = pose[:2] + r[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)  # (R, 2)
    for (x, y), hit in zip(ends, np.isfinite(scan), strict=True):
        ax.plot([pose[0], x], [pose[1], y], color=SCAN_COLOR, lw=0.3, alpha=0.35 if hit else 0.12)
    hits = ends[np.isfinite(scan)]
    ax.scatter(hits[:, 0], hits[:, 1], s=4, color=SCAN_COLOR, zorder=3)


def draw_poses(ax, poses: np.ndarray, color: str, size: float = 0.06, alpha: float = 0.6, label=None) -> None:
    """Poses as arrows of length `size` along their headings.  # (K, 3)"""
    poses = np.asarray(poses).reshape(-1, 3)
    ax.quiver(
        poses[:, 0],
        poses[:, 1],
        size * np.cos(poses[:, 2]),
        size * np.sin(poses[:, 2]),
        color=color,
        angles="xy",
        scale_units="xy",
        scale=1,
        width=0.006,
        alpha=alpha,
        label=label,
        zorder=4,
    )


def draw_path(ax, path: np.ndarray, color: str, label=None, lw: float = 1.6, alpha: float = 1.0) -> None:
    path = np.asarray(path)
    ax.plot(path[:, 0], path[:, 1], color=color, lw=lw, alpha=alpha, label=label, zorder=5)


def _panel_axes(plt, count: int, columns: int):
    """A figure with `count` map panels in rows of `columns`; the unused axes hidden."""
    rows = int(np.ceil(count / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(3 * columns, 3 * rows), squeeze=False)
    for ax in axes.ravel()[count:]:
        ax.axis("off")
    return fig, axes


def _save_with_legend(plt, fig, axes, out: Path) -> None:
    """One legend (the first panel's entries) under the panels, then save and close."""
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(out, dpi=110)
    plt.close(fig)


def scene_grid(out: Path, panels: list[dict], columns: int = 4) -> Path:
    """Scenes with obstacles, scan, samples and the chosen paths.

    Each panel: occ, pose, scan, title, and optionally samples (S, N, 3), path (the KDE's
    pick), path_scan (the scan rule's pick), expert, classical (N, 3) paths and goal (3,).
    """
    plt = _plt()
    fig, axes = _panel_axes(plt, len(panels), columns)
    for ax, p in zip(axes.ravel(), panels, strict=False):
        draw_map(ax, p["occ"], p.get("title", ""))
        draw_scan(ax, p["pose"], p["scan"])
        if p.get("samples") is not None:
            for s in p["samples"]:
                draw_path(ax, s, MODEL_COLOR, lw=0.4, alpha=0.25)
        if p.get("loc_samples") is not None:
            draw_poses(ax, p["loc_samples"], "#8c564b", alpha=0.5, label="localizer samples")
        if p.get("expert") is not None:
            draw_path(ax, p["expert"], EXPERT_COLOR, "expert (true start)", lw=3.5, alpha=0.45)
        if p.get("classical") is not None:
            draw_path(ax, p["classical"], CLASSICAL_COLOR, "classical", lw=1.2)
        if p.get("path_scan") is not None:
            draw_path(ax, p["path_scan"], SCAN_RULE_COLOR, "diffusion, scan rule", lw=1.2)
            draw_poses(ax, p["path_scan"][:1], SCAN_RULE_COLOR, size=0.1, alpha=1.0)
        if p.get("path") is not None:
            draw_path(ax, p["path"], MODEL_COLOR, "diffusion, KDE")
            draw_poses(ax, p["path"][:1], MODEL_COLOR, size=0.1, alpha=1.0)
        draw_poses(ax, p["pose"], SCAN_COLOR, size=0.1, alpha=1.0)
        if p.get("goal") is not None:
            ax.scatter(*p["goal"][:2], marker="*", s=80, color="#17becf", zorder=6)
    _save_with_legend(plt, fig, axes, out)
    return out


def ambiguity_figure(out: Path, scenes: list, samples: list[np.ndarray], classical: list[np.ndarray]) -> Path:
    """Sample clouds on the ambiguous maps (top) and histograms of the sampled headings (bottom).

    samples[i] (S, 3) diffusion samples of scene i; classical[i] (C, 3) the matcher's candidates.
    """
    plt = _plt()
    n = len(scenes)
    fig, axes = plt.subplots(
        2, n, figsize=(3 * n, 5.4), gridspec_kw={"height_ratios": [3, 1.4]}, squeeze=False
    )
    for i, (scene, s, c) in enumerate(zip(scenes, samples, classical, strict=True)):
        ax = axes[0, i]
        draw_map(ax, scene.occupancy, f"{scene.name} ({len(scene.modes)} modes)")
        draw_scan(ax, scene.pose, _scan_of(scene))
        draw_poses(ax, s, MODEL_COLOR, alpha=0.35)
        draw_poses(ax, c[:1], CLASSICAL_COLOR, size=0.12, alpha=1.0)
        ax.scatter(
            scene.modes[:, 0], scene.modes[:, 1], marker="o", s=90, facecolors="none", edgecolors="k", lw=1
        )
        h = axes[1, i]
        h.hist(s[:, 2], bins=np.linspace(-np.pi, np.pi, 37), color=MODEL_COLOR, alpha=0.8)
        for m in scene.modes:
            h.axvline(m[2], color="k", lw=0.8, ls="--")
        h.set_xlim(-np.pi, np.pi)
        h.set_xticks([-np.pi, -np.pi / 2, 0, np.pi / 2, np.pi], ["-π", "-π/2", "0", "π/2", "π"])
        h.set_xlabel("sampled heading φ", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _scan_of(scene) -> np.ndarray:
    from diffnav.sim.lidar import raycast

    return raycast(scene.occupancy, scene.pose)


def localization_curves_figure(out: Path, curves: dict) -> Path:
    """Fig. 6: MSE, MAE and the fraction within 2% against denoising steps; raw samples and each
    rule's pick, per family.

    curves[family] = {"steps": [...], "{metric}_{source}": [...] for metric in mse, mae,
    within_2pct and source in raw, kde, scan}, and optionally curves[family]["classical"] =
    {metric: scalar}.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    styles = {"circles": "-", "rects": "--"}
    sources = {
        "raw": ("raw", MODEL_COLOR),
        "posterior": ("posterior", POSTERIOR_COLOR),
        "kde": ("KDE", SCAN_COLOR),
        "scan": ("scan rule", SCAN_RULE_COLOR),
    }
    for family, c in curves.items():
        ls = styles.get(family, ":")
        for ax, key in zip(axes, ("mse", "mae", "within_2pct"), strict=True):
            for src, (name, color) in sources.items():
                ax.plot(
                    c["steps"],
                    c[f"{key}_{src}"],
                    ls,
                    color=color,
                    marker="o",
                    ms=3,
                    label=f"{name}, {family}",
                )
            if "classical" in c:
                ax.axhline(
                    c["classical"][key], ls=ls, color=CLASSICAL_COLOR, lw=1, label=f"classical, {family}"
                )
    for ax, name in zip(axes, ("position MSE", "position MAE", "fraction within 2%"), strict=True):
        ax.set_xscale("log")
        steps = sorted({s for c in curves.values() for s in c["steps"]})
        ax.set_xticks(steps, [str(s) for s in steps])
        ax.minorticks_off()
        ax.set_xlabel("denoising steps $N_{step}$")
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    axes[1].set_yscale("log")
    axes[2].set_ylim(0, 1.05)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def closed_loop_figure(out: Path, panels: list[dict], columns: int = 4) -> Path:
    """Closed-loop traces: the first plan, the true trajectory (orange), start and goal.

    Each panel: occ, trace (T, 3), first_path (N, 3), goal (3,), title; optionally estimate (T, 3),
    the session's estimated trajectory (dashed).
    """
    plt = _plt()
    fig, axes = _panel_axes(plt, len(panels), columns)
    for ax, p in zip(axes.ravel(), panels, strict=False):
        draw_map(ax, p["occ"], p.get("title", ""))
        draw_path(ax, p["first_path"], MODEL_COLOR, "first plan", lw=1.0, alpha=0.8)
        draw_path(ax, p["trace"], EXPERT_COLOR, "true trajectory")
        if "estimate" in p:
            ax.plot(
                *p["estimate"][:, :2].T, "--", color=POSTERIOR_COLOR, lw=1.2, label="estimated trajectory"
            )
        draw_poses(ax, p["trace"][:1], SCAN_COLOR, size=0.1, alpha=1.0)
        ax.scatter(*p["goal"][:2], marker="*", s=80, color="#17becf", zorder=6)
    _save_with_legend(plt, fig, axes, out)
    return out


def reliability_figure(out: Path, calibration: dict) -> Path:
    """Confidence bins against the fraction right, one line per family, with answer counts.

    calibration[family] = diffnav_eval.calibration.reliability(...).
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    ax.plot([0, 1], [0, 1], ":", color="grey", lw=1, label="calibrated")
    for family, r in calibration.items():
        filled = [b for b in r["bins"] if b["count"]]
        ax.plot(
            [b["confidence"] for b in filled], [b["right"] for b in filled], "o-", ms=4, label=f"{family}"
        )
        for b in filled:
            ax.annotate(str(b["count"]), (b["confidence"], b["right"]), fontsize=6, alpha=0.7)
    ax.set_xlabel("confidence (heaviest mode's weight)")
    ax.set_ylabel("fraction within 2%")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out
