"""Headless Chromium for the console's tests and benchmark: Debian's package driven by Playwright
(browsers cannot be downloaded here), and one place that says how to install it when it is missing."""

import os
from pathlib import Path

CHROMIUM = Path(os.environ.get("DIFFNAV_CHROMIUM", "/usr/bin/chromium"))
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
INSTALL = (
    "the console tests need Debian's Chromium and Playwright for Python: "
    "`apt-get update && apt-get install -y chromium` (as root; .ci/run does it) and "
    "`.venv/bin/pip install -e '.[dev]'` (playwright is in the dev extra)"
)


def launch(playwright):
    """Chromium from CHROMIUM (DIFFNAV_CHROMIUM overrides the path); a clear error when absent."""
    if not CHROMIUM.exists():
        raise RuntimeError(f"{CHROMIUM} not found: {INSTALL}")
    return playwright.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)


def sync_playwright():
    try:
        from playwright.sync_api import sync_playwright as start
    except ImportError as e:
        raise RuntimeError(f"playwright is not installed ({e}): {INSTALL}") from None
    return start()
