"""diffnav: joint global localization and path planning with diffusion on SE(2)."""

__version__ = "0.1.0"
