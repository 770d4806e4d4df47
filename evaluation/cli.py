"""`diffnav eval` and `diffnav bench` (the evaluation and the benchmarks are imported lazily)."""

import sys
from pathlib import Path
from typing import Annotated

import typer

DEFAULT_MAPS_DIR = Path(__file__).resolve().parent.parent / "maps" / "nav2"  # vendored in the repository


def _ints(text: str, name: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise typer.BadParameter(
            f"expected comma-separated integers, got {text!r}", param_hint=name
        ) from None
    if not values or min(values) < 1:
        raise typer.BadParameter(f"expected positive integers, got {text!r}", param_hint=name)
    return values


def _speeds(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise typer.BadParameter(
            f"expected comma-separated numbers, got {text!r}", param_hint="--robot-speeds"
        ) from None
    if not values or min(values) <= 0:
        raise typer.BadParameter(f"expected positive speeds, got {text!r}", param_hint="--robot-speeds")
    return values


def eval_command(
    models_dir: Annotated[
        Path, typer.Option(help="Directory of model bundles (one per subdirectory).")
    ] = Path("models"),
    out: Annotated[Path, typer.Option(help="Report directory: README.md, PNGs, results.json.")] = Path(
        "reports"
    ),
    scenes: Annotated[int, typer.Option(min=1, help="Held-out scenes per family (the paper: 512).")] = 512,
    closed_loop_scenes: Annotated[
        int | None, typer.Option(min=1, help="Closed-loop runs per family (default: --scenes).")
    ] = None,
    closed_loop_frames: Annotated[
        int, typer.Option(min=1, help="Control steps before a run gives up.")
    ] = 200,
    robot_scenes: Annotated[
        int, typer.Option(min=1, help="Robot runs per family and speed (sessions through the engine).")
    ] = 64,
    robot_speeds: Annotated[str, typer.Option(help="Robot speeds, cells per replan, comma-separated.")] = (
        "0.25,1,2,3"
    ),
    real_poses: Annotated[int, typer.Option(min=1, help="Random free poses per real map.")] = 64,
    samples: Annotated[int, typer.Option(min=1, help="Diffusion samples per scene (the paper: 64).")] = 64,
    steps: Annotated[str, typer.Option(help="Table I N_iter values, comma-separated.")] = "5,15,50",
    curve_steps: Annotated[
        str, typer.Option(help="Fig. 6 denoising steps, comma-separated.")
    ] = "1,2,5,10,20,50",
    maps_dir: Annotated[
        Path, typer.Option(help="ROS map YAMLs for the real-map section.")
    ] = DEFAULT_MAPS_DIR,
    parts: Annotated[
        str,
        typer.Option(
            help="Sections to run: table1,curves,calibration,ambiguity,closed-loop,robots,real-maps."
        ),
    ] = "table1,curves,calibration,ambiguity,closed-loop,robots,real-maps",
    seed: Annotated[int, typer.Option(help="Seed of the test scenes and the samplers.")] = 0,
) -> None:
    """Reproduce the paper's results beside the classical baseline and write the report."""
    if not models_dir.is_dir():
        raise typer.BadParameter(f"{models_dir} is not a directory", param_hint="--models-dir")
    from diffnav_eval.evaluate import PARTS, run_evaluation

    chosen = tuple(p.strip() for p in parts.split(",") if p.strip())
    if not chosen or set(chosen) - set(PARTS):
        raise typer.BadParameter(f"choose from {', '.join(PARTS)}, got {parts!r}", param_hint="--parts")
    run_evaluation(
        models_dir,
        out,
        scenes=scenes,
        closed_loop_scenes=closed_loop_scenes,
        closed_loop_frames=closed_loop_frames,
        robot_scenes=robot_scenes,
        robot_speeds=_speeds(robot_speeds),
        real_poses=real_poses,
        samples=samples,
        table_steps=_ints(steps, "--steps"),
        curve_steps=_ints(curve_steps, "--curve-steps"),
        maps_dir=maps_dir,
        parts=chosen,
        seed=seed,
        command=" ".join(["diffnav", "eval", *sys.argv[2:]]) if len(sys.argv) > 1 else "diffnav eval",
        log=lambda msg: typer.echo(msg, err=True),
    )
    typer.echo(f"wrote {out / 'README.md'}")


def bench_command(
    models_dir: Annotated[
        Path | None,
        typer.Option(help="Bundles to time (default: random-init real-size models, with eager torch)."),
    ] = None,
    out: Annotated[Path, typer.Option(help="Where bench.md and bench.json go.")] = Path("reports"),
    sections: Annotated[
        str, typer.Option(help="Any of engine,server,classical.")
    ] = "engine,server,classical",
    runs: Annotated[
        str | None,
        typer.Option(
            help="LOC_RUN,JOINT_RUN: the bundles' training runs, for eager torch beside --models-dir."
        ),
    ] = None,
) -> None:
    """Engine vs eager torch, in-process vs REST vs gRPC, batching, and the classical baseline."""
    chosen = tuple(s.strip() for s in sections.split(",") if s.strip())
    if not chosen or set(chosen) - {"engine", "server", "classical"}:
        raise typer.BadParameter(
            f"choose from engine, server, classical; got {sections!r}", param_hint="--sections"
        )
    if models_dir is not None and not models_dir.is_dir():
        raise typer.BadParameter(f"{models_dir} is not a directory", param_hint="--models-dir")
    run_dirs = [Path(r.strip()) for r in runs.split(",")] if runs else None
    if run_dirs is not None and (len(run_dirs) != 2 or not all(r.is_dir() for r in run_dirs)):
        raise typer.BadParameter(
            f"need two run directories LOC_RUN,JOINT_RUN, got {runs!r}", param_hint="--runs"
        )
    from diffnav_eval.bench import run_bench

    results = run_bench(models_dir, out, chosen, log=lambda msg: typer.echo(msg, err=True), runs=run_dirs)
    typer.echo(f"{results['device']}\n")
    typer.echo("\n".join(results["table"]))
    typer.echo(f"\nwrote {out / 'bench.md'}")
