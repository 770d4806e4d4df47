"""`diffnav data`: generate scenario datasets and draw one scenario (matplotlib imported lazily)."""

from pathlib import Path
from typing import Annotated

import typer

from diffnav.sim.worlds import KINDS

app = typer.Typer(no_args_is_help=True, add_completion=False, help="Generate and inspect scenario datasets.")


@app.command()
def generate(
    kind: Annotated[str, typer.Option(help=f"world family: {' | '.join(KINDS)}")],
    count: Annotated[int, typer.Option(help="number of scenarios")],
    out: Annotated[Path, typer.Option(help="output directory")],
    seed: Annotated[int, typer.Option(help="dataset seed (shard k uses the seed sequence (seed, k))")] = 0,
    workers: Annotated[int, typer.Option(help="worker processes")] = 1,
    shard_size: Annotated[int, typer.Option(help="scenarios per shard file")] = 1000,
) -> None:
    """Write COUNT scenarios as shards to OUT; rerun the same command to resume."""
    from diffnav.sim.dataset import generate as generate_dataset

    try:
        meta = generate_dataset(kind, count, seed, out, workers=workers, shard_size=shard_size)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    typer.echo(f"{count} scenarios in {out}; discarded: {meta['discarded'] or 'none'}")


@app.command()
def show(
    directory: Annotated[Path, typer.Argument(help="dataset directory")],
    out: Annotated[Path, typer.Option(help="PNG file to write")],
    index: Annotated[int, typer.Option(help="scenario index")] = 0,
) -> None:
    """Draw one scenario like the paper's Fig. 5: obstacles blue, expert path orange, scan red."""
    from diffnav.sim.dataset import load_scenario

    try:
        draw_scenario(load_scenario(directory, index), out)
    except (ValueError, OSError) as error:
        raise typer.BadParameter(str(error)) from None
    typer.echo(f"wrote {out}")


def draw_scenario(scenario: dict, out: Path) -> None:
    """Render one scenario (a dict of one shard row) to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Circle, Rectangle

    fig, ax = plt.subplots(figsize=(5, 5))
    ax.imshow(scenario["occupancy"], origin="lower", extent=(-1, 1, -1, 1), cmap="Blues", vmax=3, alpha=0.6)
    blue = "tab:blue"
    for cx, cy, r in scenario["circles"][~np.isnan(scenario["circles"][:, 0])]:
        ax.add_patch(Circle((cx, cy), r, color=blue, alpha=0.8))
    for cx, cy, hw, hh, angle in scenario["rects"][~np.isnan(scenario["rects"][:, 0])]:
        c, s = np.cos(angle), np.sin(angle)
        corner = (cx - c * hw + s * hh, cy - s * hw - c * hh)
        ax.add_patch(Rectangle(corner, 2 * hw, 2 * hh, angle=np.degrees(angle), color=blue, alpha=0.8))
    start, path, scan = scenario["start"], scenario["path"], scenario["scan_noisy"]
    theta = start[2] + 2 * np.pi * np.arange(len(scan)) / len(scan)
    reach = np.where(np.isfinite(scan), scan, 3.0)
    for t, r, hit in zip(theta, reach, np.isfinite(scan), strict=True):
        end = start[:2] + r * np.array([np.cos(t), np.sin(t)])
        ax.plot([start[0], end[0]], [start[1], end[1]], color="red", lw=0.6, alpha=0.8 if hit else 0.2)
    ax.plot(path[:, 0], path[:, 1], "-o", color="orange", ms=2.5, lw=1.5)
    ax.quiver(
        path[:, 0],
        path[:, 1],
        np.cos(path[:, 2]),
        np.sin(path[:, 2]),
        color="darkorange",
        scale=60,
        width=0.003,
    )
    ax.plot(*start[:2], "o", color="black", ms=5)
    ax.plot(*scenario["goal"][:2], "*", color="black", ms=9)
    ax.set(xlim=(-1, 1), ylim=(-1, 1), aspect="equal", xticks=[], yticks=[])
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
