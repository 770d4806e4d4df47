"""The web console (/console): static HTML, CSS and JavaScript shipped in the package
(server/console/, package data), served by the REST app; the page calls the public API only."""

from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

CONSOLE_DIR = Path(__file__).resolve().parent / "console"
PREFIX = "/console"


class ConsoleFiles:
    """The console's StaticFiles, named in scope["route"] so request metrics count its files under
    "GET /console" (a mount sets no route of its own: they would be "unmatched", like a 404)."""

    path = PREFIX

    def __init__(self):
        self.files = StaticFiles(directory=CONSOLE_DIR, html=True)

    async def __call__(self, scope, receive, send):
        scope["route"] = self
        await self.files(scope, receive, send)


def mount_console(app: FastAPI) -> None:
    """/console/ serves index.html (?demo=1 runs the shipped demo scene); /console redirects there."""
    app.mount(PREFIX, ConsoleFiles(), name="console")
