"""The `diffnav` command: one typer app whose subcommands live beside the code they drive.

Each subcommand module keeps its heavy imports (torch, matplotlib, onnxruntime) inside
its functions, so `diffnav --help` starts fast and `diffnav serve` never imports torch.
"""

import typer
from diffnav_eval.cli import bench_command, eval_command
from diffnav_export.cli import export_command
from diffnav_server.cli import serve_command

from diffnav.sim.cli import app as data_app
from diffnav.train.cli import train_command

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
    help=__doc__.splitlines()[0],
)
app.add_typer(data_app, name="data", help="Generate and inspect scenario datasets.")
app.command("train", help="Train the localizer or the joint model.")(train_command)
app.command("export", help="Export a training run to an ONNX/TorchScript model bundle.")(export_command)
app.command("serve", help="Serve the REST and gRPC APIs on the bundled models.")(serve_command)
app.command("eval", help="Evaluate models against the paper and the classical baseline.")(eval_command)
app.command("bench", help="Run the speed benchmarks side by side.")(bench_command)


def main() -> None:
    app()
