"""diffnav evaluation package."""
