"""`python -m diffnav.train ...`: the `diffnav train` command without the rest of the CLI."""

import typer

from diffnav.train.cli import train_command

typer.run(train_command)
