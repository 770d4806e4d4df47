"""The console's static files ship in the wheel (package data), so `pip install diffnav` serves /console."""

import shutil
import subprocess
import sys
import zipfile

from tests.repo_paths import REPO

CONSOLE = REPO / "server" / "console"
SOURCES = ("pyproject.toml", "setup.py", "README.md", "diffnav", "export", "server", "evaluation")


def test_wheel_carries_every_console_file(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCES:  # the Dockerfile's build context, without the tree's build/ and egg-info
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(REPO / name, src / name)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(src),
        ],
        check=True,
    )
    (wheel,) = tmp_path.glob("diffnav-*.whl")
    shipped = {n for n in zipfile.ZipFile(wheel).namelist() if n.startswith("diffnav_server/console/")}
    pages = {
        f"diffnav_server/console/{p.name}"
        for p in CONSOLE.iterdir()
        if p.suffix in (".html", ".css", ".js", ".json")
    }
    assert {"diffnav_server/console/index.html", "diffnav_server/console/demo.json"} <= pages
    assert shipped == pages  # make_demo.py (the demo's generator) stays in the repository
