"""diffnav server package."""
