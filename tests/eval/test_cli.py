"""`diffnav eval` / `diffnav bench` reject bad options with a clear message before doing any work."""

import pytest
import typer
from diffnav_eval.cli import bench_command, eval_command
from typer.testing import CliRunner


def _app() -> typer.Typer:
    app = typer.Typer()
    app.command("eval")(eval_command)
    app.command("bench")(bench_command)
    return app


@pytest.mark.parametrize(
    "args, message",
    [
        (["eval", "--models-dir", "/nonexistent"], "is not a directory"),
        (["eval", "--models-dir", ".", "--parts", "table1,bogus"], "choose from"),
        (["eval", "--models-dir", ".", "--steps", "5,x"], "comma-separated integers"),
        (["eval", "--models-dir", ".", "--curve-steps", "0"], "positive integers"),
        (["bench", "--sections", "gpu"], "choose from"),
        (["bench", "--runs", "checkpoints/joint"], "need two run directories"),
        (["bench", "--runs", "/nonexistent,/nonexistent"], "need two run directories"),
    ],
)
def test_bad_options_exit_with_a_message(args, message):
    result = CliRunner().invoke(_app(), args)
    assert result.exit_code == 2
    assert message in result.output
