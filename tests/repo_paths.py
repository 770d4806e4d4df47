"""Paths the tests share: the checkout and the shared/ folder that lies beside it (here and in CI)."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED_MAPS = REPO.parent / "shared" / "maps"  # ROS map_server maps (YAML + PGM)
