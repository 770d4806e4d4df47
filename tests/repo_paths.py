"""Paths the tests share: the checkout and the data vendored in it (a lone clone has everything)."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NAV2_MAPS = REPO / "maps" / "nav2"  # ROS map_server maps (YAML + PGM), vendored with their license
