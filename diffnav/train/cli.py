"""`diffnav train`: train the localizer or the joint model in a run directory.

Imported by the CLI at start, so torch and the training modules load inside the command.
"""

from pathlib import Path
from typing import Annotated

import typer

DEFAULT_BATCH = {"localizer": (32, 16), "joint": (8, 8)}  # (maps per batch, noisy samples per map)
EVAL_SCENES = 32  # held-out scenes per periodic evaluation (64 samples each)


def train_command(
    model: Annotated[str, typer.Option("--model", help="localizer | joint")],
    out: Annotated[Path, typer.Option("--out", help="run directory (checkpoints, logs, curve.png)")],
    data: Annotated[
        list[Path] | None,
        typer.Option(
            "--data",
            help="dataset dir from `diffnav data generate` (required for joint); repeat to pool several",
        ),
    ] = None,
    resume: Annotated[bool, typer.Option("--resume", help="continue the run in --out exactly")] = False,
    minutes: Annotated[
        float, typer.Option("--minutes", help="wall-clock minutes to train in this launch")
    ] = 60.0,
    seed: Annotated[int, typer.Option("--seed", help="seed of data, noise and initialization")] = 0,
    device: Annotated[str, typer.Option("--device", help="auto | cpu | cuda")] = "auto",
    threads: Annotated[int, typer.Option("--threads", help="torch CPU threads (0 = torch's default)")] = 0,
    eval_data: Annotated[
        Path | None,
        typer.Option("--eval-data", help="joint: held-out dataset (default: the last scenes of --data)"),
    ] = None,
    init_localizer: Annotated[
        Path | None,
        typer.Option(
            "--init-localizer",
            help="joint: set encoder H and the branch from this localizer run (also on --resume)",
        ),
    ] = None,
    freeze_localizer: Annotated[
        bool,
        typer.Option("--freeze-localizer", help="joint: train the path part only, H and the branch fixed"),
    ] = False,
    maps: Annotated[int, typer.Option("--maps", help="maps per batch (0 = default)")] = 0,
    per_map: Annotated[int, typer.Option("--per-map", help="noisy samples per map (0 = default)")] = 0,
    eval_every: Annotated[float, typer.Option("--eval-every", help="minutes between evaluations")] = 10.0,
    lr: Annotated[
        float, typer.Option("--lr", help="Adam learning rate (lower it to fine-tune on --resume)")
    ] = 5e-4,
    distill_from: Annotated[
        Path | None,
        typer.Option(
            "--distill-from",
            help="localizer: learn this run's denoiser output instead of the clean poses (distillation)",
        ),
    ] = None,
    depth: Annotated[
        int,
        typer.Option(
            "--depth", help="with --distill-from: residual blocks of the student (0 = the teacher's)"
        ),
    ] = 0,
    worlds: Annotated[
        str,
        typer.Option(
            "--worlds",
            help="localizer: training worlds, circles | rects | both | floor | indoor (may change on resume)",
        ),
    ] = "circles",
) -> None:
    """Train a model; Ctrl-C is safe after the first checkpoint (resume with --resume)."""
    from diffnav.train.data import LOCALIZER_WORLDS
    from diffnav.train.run import launch

    if model not in DEFAULT_BATCH:
        raise typer.BadParameter(f"--model must be localizer or joint, got {model!r}")
    if device not in ("auto", "cpu", "cuda"):
        raise typer.BadParameter(f"--device must be auto, cpu or cuda, got {device!r}")
    if worlds not in LOCALIZER_WORLDS:
        raise typer.BadParameter(f"--worlds must be one of {', '.join(LOCALIZER_WORLDS)}, got {worlds!r}")
    if minutes <= 0:
        raise typer.BadParameter("--minutes must be positive")
    default_maps, default_per_map = DEFAULT_BATCH[model]
    try:
        figures = launch(
            kind=model,
            out=out,
            data=data,
            resume=resume,
            minutes=minutes,
            seed=seed,
            device=device,
            threads=threads,
            eval_data=eval_data,
            init_localizer=init_localizer,
            maps=maps or default_maps,
            per_map=per_map or default_per_map,
            eval_every=eval_every,
            eval_scenes=EVAL_SCENES,
            lr=lr,
            freeze_localizer=freeze_localizer,
            distill_from=distill_from,
            depth=depth,
            worlds=worlds,
        )
    except (FileNotFoundError, FileExistsError, ValueError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from err
    typer.echo(f"done: {figures}")
