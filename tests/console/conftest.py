"""A real server on the bundled models (models/) and headless Chromium pages on its /console.

Every page records the browser's console errors and uncaught exceptions; tests assert there are
none. Screenshots are test artifacts: in the test's tmp dir and copied to $DIFFNAV_ARTIFACTS
(default build/console-artifacts/, ignored by git).
"""

import os
import shutil
from pathlib import Path

import pytest

from tests.console.browser import launch, sync_playwright
from tests.repo_paths import REPO
from tests.server.conftest import ServerProcess

ARTIFACTS = Path(os.environ.get("DIFFNAV_ARTIFACTS", REPO / "build" / "console-artifacts"))
VIEWPORT = {"width": 1440, "height": 900}


@pytest.fixture(scope="module")
def console_server(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("console") / "data"
    proc = ServerProcess(REPO / "models", data_dir).start()
    yield proc
    proc.stop()


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


class Page:
    """A Playwright page on the console server, with the browser's console errors collected."""

    def __init__(self, page, url: str, tmp_path: Path):
        self.page, self.url, self.tmp_path = page, url, tmp_path
        self.errors: list[str] = []
        page.on("console", lambda m: m.type == "error" and self.errors.append(f"console: {m.text}"))
        page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))

    def open(self, query: str = "") -> None:
        self.page.goto(f"{self.url}/console/{query}")
        self.page.wait_for_selector("body[data-ready='1']", timeout=30_000)

    def state(self, expr: str):
        """A value of the page's state (window.diffnavConsole.state), e.g. 'plan.path'."""
        return self.page.evaluate(f"() => window.diffnavConsole.state.{expr}")

    def screenshot(self, name: str) -> Path:
        path = self.tmp_path / name
        self.page.screenshot(path=str(path))
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        shutil.copy(path, ARTIFACTS / name)
        return path


@pytest.fixture
def console(browser, console_server, tmp_path):
    context = browser.new_context(viewport=VIEWPORT)
    try:
        yield Page(context.new_page(), console_server.url, tmp_path)
    finally:
        context.close()
