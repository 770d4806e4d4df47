"""diffnav export package."""
