"""numpy diffusion core: EDM schedule, wrapped normal on SO(2), sampler and sample selection."""

from diffnav.diffusion.edm import EDMSchedule, loss_weight, precond, sigma_steps
from diffnav.diffusion.sampler import Churn, Solver, sample, solve, warm_start
from diffnav.diffusion.selection import (
    kde_select,
    path_collides_raster,
    scan_select,
    shortest_agreeing,
    usable_paths,
)

__all__ = [
    "Churn",
    "EDMSchedule",
    "Solver",
    "kde_select",
    "loss_weight",
    "path_collides_raster",
    "precond",
    "sample",
    "scan_select",
    "shortest_agreeing",
    "sigma_steps",
    "solve",
    "usable_paths",
    "warm_start",
]
