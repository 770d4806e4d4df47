"""Scenario simulator: worlds, rasters, LIDAR, expert planner and datasets (numpy only)."""
