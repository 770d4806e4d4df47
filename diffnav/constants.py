"""Project-wide constants of the normalized frame (see docs/DESIGN.md)."""

import math

MAP_SIZE = 64  # raster cells per side of the normalized square [-1, 1]^2
CELL = 2.0 / MAP_SIZE  # one pixel in normalized units
NUM_RAYS = 64  # LIDAR rays over the full circle, ray k at heading + 2*pi*k/NUM_RAYS
HORIZON = 32  # poses per path (divisible by 8 for the 3-stage 1D U-Net)
NO_HIT_RANGE = 4.0  # network-side range of a ray that hit nothing (> 2*sqrt(2))
RAY_ANGLES = tuple(2.0 * math.pi * k / NUM_RAYS for k in range(NUM_RAYS))
