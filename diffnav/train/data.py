"""Training batches: on-the-fly scenes for the localizer, stored expert scenes for the joint model.

Both reuse one map encoding for many noisy samples: a batch holds M maps and B = M * K
samples, `map_index[b]` naming sample b's map (the denoiser graph's own batching rule).
Batches are numpy dicts; every random draw comes from one np.random.Generator, whose
state goes into the checkpoint so a resumed run sees the same batches.
"""

import numpy as np

from diffnav.constants import NO_HIT_RANGE
from diffnav.sim.indoor import localizer_batch
from diffnav.sim.lidar import add_range_noise, raycast
from diffnav.sim.scenario import POSE_CLEARANCE, free_cells, sample_free_pose
from diffnav.sim.worlds import KINDS, rasterize, sample_world


def network_scan(ranges: np.ndarray) -> np.ndarray:
    """Dataset ranges (inf = no hit) -> network input (no hit = NO_HIT_RANGE), float32."""
    return np.where(np.isfinite(ranges), ranges, NO_HIT_RANGE).astype(np.float32)


def sample_rasters(kind: str, count: int, rng: np.random.Generator) -> tuple[list, np.ndarray]:
    """`count` random worlds whose rasters have room for a pose.  # -> worlds, (count, 64, 64) bool"""
    worlds, rasters = [], []
    while len(worlds) < count:
        world = sample_world(kind, rng)
        occ = rasterize(world)
        if free_cells(occ, POSE_CLEARANCE).any():
            worlds.append(world)
            rasters.append(occ)
    return worlds, np.stack(rasters)


def localization_scenes(kind: str, count: int, rng: np.random.Generator) -> dict:
    """One robot pose and noisy scan per fresh world (held-out evaluation scenes)."""
    worlds, occ = sample_rasters(kind, count, rng)
    start = sample_free_pose(occ, rng)  # (count, 3)
    scan = add_range_noise(raycast(occ, start), rng)  # (count, 64)
    return {"worlds": worlds, "occupancy": occ, "start": start, "scan_noisy": scan}


LOCALIZER_WORLDS = (*KINDS, "indoor")  # `diffnav train --worlds`: raster families, or metric indoor worlds


class LocalizerStream:
    """Fresh worlds every batch (a raster costs well under a millisecond); K poses per map.

    "indoor": metric indoor worlds (diffnav.sim.indoor.localizer_batch: 10-40 m at 0.05 m,
    max-pooled to the raster as the server resamples a real map, real-LIDAR scans cast at full
    resolution); ~70 ms a map, so such a run is bound by its data on this CPU."""

    def __init__(self, kind: str, maps: int, poses_per_map: int, rng: np.random.Generator):
        if kind not in LOCALIZER_WORLDS:
            raise ValueError(f"unknown worlds {kind!r}; expected one of {', '.join(LOCALIZER_WORLDS)}")
        self.kind, self.maps, self.poses_per_map, self.rng = kind, maps, poses_per_map, rng

    def next(self) -> dict:
        if self.kind == "indoor":
            return localizer_batch(self.rng, self.maps, self.poses_per_map)
        _, occ = sample_rasters(self.kind, self.maps, self.rng)  # (M, 64, 64)
        poses = sample_free_pose(occ, self.rng, n=self.poses_per_map).reshape(-1, 3)  # (B, 3)
        map_index = np.repeat(np.arange(self.maps), self.poses_per_map)  # (B,)
        scan = add_range_noise(raycast(occ, poses, map_index=map_index), self.rng)  # (B, 64)
        return {
            "occupancy": occ[:, None].astype(np.float32),  # (M, 1, 64, 64)
            "x0": poses[:, None].astype(np.float32),  # (B, 1, 3)
            "scan": network_scan(scan),
            "map_index": map_index,
        }


def d4_transform(occ, poses, scan, k: int, mirror: bool):
    """Rotate a scene by k * 90 degrees counter-clockwise, then mirror x -> -x if asked.

    occ (..., H, W) with row 0 at y = -1, poses (..., 3), scan (..., R) relative to the
    heading. The circle worlds' distribution is invariant under these 8 maps, so they
    multiply the stored expert scenes for free.
    """
    angle = k * np.pi / 2.0
    c, s = np.cos(angle), np.sin(angle)
    x = c * poses[..., 0] - s * poses[..., 1]
    y = s * poses[..., 0] + c * poses[..., 1]
    phi = poses[..., 2] + angle
    occ = np.rot90(occ, -k, axes=(-2, -1))  # occ'[i, j] = occ[H-1-j, i] for k = 1: the world turns CCW
    if mirror:
        x, phi = -x, np.pi - phi
        occ = occ[..., ::-1]
        scan = np.roll(scan[..., ::-1], 1, axis=-1)  # ray k -> ray -k
    phi = np.pi - np.mod(np.pi - phi, 2.0 * np.pi)
    return np.ascontiguousarray(occ), np.stack([x, y, phi], axis=-1).astype(poses.dtype), scan


class JointStream:
    """Stored expert scenes: M scenes per batch, each with K noise draws, randomly D4-transformed."""

    def __init__(self, data: dict, maps: int, draws: int, rng: np.random.Generator, augment: bool = True):
        self.data, self.maps, self.draws, self.rng, self.augment = data, maps, draws, rng, augment
        self.count = len(data["occupancy"])

    def next(self) -> dict:
        idx = self.rng.integers(0, self.count, self.maps)  # (M,)
        occ = self.data["occupancy"][idx].astype(np.float32)  # (M, 64, 64)
        path = self.data["path"][idx].astype(np.float32)  # (M, 32, 3)
        goal = self.data["goal"][idx].astype(np.float32)  # (M, 3)
        scan = network_scan(self.data["scan_noisy"][idx])  # (M, 64)
        if self.augment:
            ks = self.rng.integers(0, 4, self.maps)
            mirrors = self.rng.random(self.maps) < 0.5
            for m in range(self.maps):
                both = np.concatenate([path[m], goal[m][None]])  # (33, 3)
                occ[m], both, scan[m] = d4_transform(occ[m], both, scan[m], int(ks[m]), bool(mirrors[m]))
                path[m], goal[m] = both[:-1], both[-1]
        map_index = np.repeat(np.arange(self.maps), self.draws)  # (B,)
        return {
            "occupancy": occ[:, None],  # (M, 1, 64, 64)
            "x0": path[map_index],  # (B, 32, 3)
            "scan": scan[map_index],  # (B, 64)
            "goal": goal[map_index],  # (B, 3)
            "map_index": map_index,
        }
