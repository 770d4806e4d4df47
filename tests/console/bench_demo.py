"""Benchmark (not a test): how long /console?demo=1 takes to draw map, samples and path.

Starts a server on the bundled models, opens the demo `--runs` times in fresh browser contexts
(cold page, warm server after the first) and prints the page's own mark, `timings.demo_drawn`
(performance.now() at the paint after localize and plan answered: ms since navigation start).
`--screenshot PATH` keeps the last run's page (docs/console.png is made this way).

    .venv/bin/python tests/console/bench_demo.py --runs 10 [--screenshot docs/console.png]
"""

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from tests.console.browser import launch, sync_playwright  # noqa: E402
from tests.console.conftest import VIEWPORT  # noqa: E402
from tests.server.conftest import ServerProcess  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--screenshot", type=Path, default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        server = ServerProcess(REPO / "models", Path(tmp) / "data").start()
        browser = launch(p)
        try:
            drawn = []
            for _ in range(args.runs):
                context = browser.new_context(viewport=VIEWPORT)
                page = context.new_page()
                page.goto(f"{server.url}/console/?demo=1")
                page.wait_for_selector("body[data-demo='drawn']", timeout=60_000)
                drawn.append(page.evaluate("() => window.diffnavConsole.state.timings"))
                if args.screenshot:
                    page.screenshot(path=str(args.screenshot))
                context.close()
        finally:
            browser.close()
            server.stop()
    for mark in ("connected", "demo_map_posted", "demo_answered", "demo_drawn"):
        ms = [t[mark] for t in drawn]
        print(
            f"{mark:>16} (ms since navigation start), {args.runs} runs: first {ms[0]:.0f}, "
            f"median {statistics.median(ms):.0f}, min {min(ms):.0f}, max {max(ms):.0f}"
        )


if __name__ == "__main__":
    main()
