"""The web console (/console): static HTML, CSS and JavaScript shipped in the package
(server/console/, package data), served by the REST app; the page calls the public API only."""

from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

CONSOLE_DIR = Path(__file__).resolve().parent / "console"


def mount_console(app: FastAPI) -> None:
    """/console/ serves index.html (?demo=1 runs the shipped demo scene); /console redirects there."""
    app.mount("/console", StaticFiles(directory=CONSOLE_DIR, html=True), name="console")
