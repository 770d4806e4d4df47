"""`diffnav export RUN_DIR --out models/NAME`: a training run -> a model bundle (torch imported lazily)."""

from pathlib import Path
from typing import Annotated

import typer


def export_command(
    run_dir: Annotated[Path, typer.Argument(help="Training run directory (diffnav train --out).")],
    out: Annotated[Path, typer.Option("--out", help="Bundle directory to write, e.g. models/joint.")],
    name: Annotated[str | None, typer.Option(help="Model name (default: the --out folder's name).")] = None,
    version: Annotated[str | None, typer.Option(help="Model version (default: the run's, else 1).")] = None,
    default: Annotated[
        bool,
        typer.Option(
            "--default", help="Mark as the default of its kind (a joint one: the server's default)."
        ),
    ] = False,
    sigma_max: Annotated[
        float | None,
        typer.Option("--sigma-max", help="Sampling schedule's sigma_max (default: the run's record)."),
    ] = None,
    churn: Annotated[
        float | None,
        typer.Option("--churn", help="EDM's S_churn for sampling (0: deterministic; default: the run's)."),
    ] = None,
    churn_sigma_min: Annotated[
        float | None, typer.Option("--churn-sigma-min", help="Churn only at sigma >= this (EDM's S_min).")
    ] = None,
    lower_order_final: Annotated[
        bool | None,
        typer.Option(
            "--lower-order-final/--no-lower-order-final",
            help="Heun runs: an Euler step on the last interval before sigma = 0 (default: the run's).",
        ),
    ] = None,
    stop_at_sigma_min: Annotated[
        bool | None,
        typer.Option(
            "--stop-at-sigma-min/--no-stop-at-sigma-min",
            help="Deterministic runs end at sigma_min without the last denoiser call (default: the run's).",
        ),
    ] = None,
    sde_eta: Annotated[
        float | None,
        typer.Option(
            "--sde-eta", help="Stochastic runs use DPM-Solver++(2M) SDE with this eta (0: EDM with churn)."
        ),
    ] = None,
    stochastic_min_steps: Annotated[
        int | None,
        typer.Option(
            "--stochastic-min-steps",
            "--churn-min-steps",  # its name up to bundle 0.3, when churn was the only stochastic sampler
            help="Runs of fewer steps sample deterministically.",
        ),
    ] = None,
) -> None:
    """Export the run's encoder and denoiser to ONNX and TorchScript, with manifest.json."""
    if not Path(run_dir).is_dir():
        typer.echo(f"error: {run_dir} is not a directory", err=True)
        raise typer.Exit(2)
    from diffnav_export.bundle import export_bundle

    from diffnav.train.checkpoint import load_run

    try:
        model, info = load_run(run_dir)
    except (FileNotFoundError, KeyError, ValueError) as e:
        typer.echo(f"error: cannot load the run in {run_dir}: {e}", err=True)
        raise typer.Exit(2) from e
    chosen = {  # sampling choices: the weights do not depend on them
        "sigma_max": sigma_max,
        "churn": churn,
        "churn_sigma_min": churn_sigma_min,
        "lower_order_final": lower_order_final,
        "stop_at_sigma_min": stop_at_sigma_min,
        "sde_eta": sde_eta,
        "stochastic_min_steps": stochastic_min_steps,
    }
    info = info | {"sampler": info.get("sampler", {}) | {k: v for k, v in chosen.items() if v is not None}}
    card = Path(run_dir) / "MODEL.md"
    manifest = export_bundle(model.eval(), info, out, name, version, default=default, model_card=card)
    params = manifest.parameters["total"]
    typer.echo(f"exported {manifest.ref} ({manifest.kind}, {params:,} parameters) to {out}")
