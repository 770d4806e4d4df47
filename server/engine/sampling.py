"""The engine's sampling: a request's conditioning rows, the denoiser through the dynamic
batcher, and the numpy sampler of diffnav.diffusion driving it on one model.

A part of `Engine` (diffnav_server.engine.engine) kept apart from the requests that use it;
the engine sets the batcher, lock and counts it reads.
"""

from contextlib import nullcontext

import numpy as np
from diffnav_server.engine.errors import InvalidError
from diffnav_server.registry import LoadedModel

from diffnav.diffusion import EDMSchedule, path_collides_raster, sample, sigma_steps


class Sampling:
    """Sampling of `Engine`: samples from noise (or from a known start) for one request."""

    def _cond(self, model: LoadedModel, scan_n: np.ndarray, goal_n: np.ndarray | None, batch: int) -> dict:
        """The per-row conditioning of `batch` samples of one request.  # scan (B, R), goal (B, 3)"""
        cond = {"scan": np.repeat(scan_n[None], batch, axis=0), "map_index": np.zeros(batch, dtype=np.int64)}
        if model.kind == "joint":
            goal = np.zeros(3) if goal_n is None else goal_n
            cond["goal"] = np.repeat(goal.astype(np.float32)[None], batch, axis=0)
        return cond

    def _denoiser(self, model: LoadedModel, features: dict, features_key, batched: bool = True):
        """The sampler's `denoise(x, sigma, cond)` for this model and these encoded maps (cond's
        map_index rows into them), through the batcher unless `batched` is False (or it is off)."""

        def denoise(x, sigma, cond):
            feeds = {"x": x.astype(np.float32), "sigma": sigma.astype(np.float32), **cond}
            if batched and self.batcher is not None:
                return self.batcher.run(model, feeds, features, features_key)
            with self._lock:
                self._counts["direct_calls"] += 1
            return model.denoiser.run(feeds | features)[0]

        return denoise

    def _sampling(self):
        return self.batcher.caller() if self.batcher is not None else nullcontext()

    @staticmethod
    def _schedule(model: LoadedModel) -> EDMSchedule:
        return model.manifest.schedule.edm()

    def _sample(self, model, enc, cond, num_samples, steps, rng, start=None) -> np.ndarray:
        """Samples from noise; `start` (3,): a known first pose (a localized robot).  # (B, N, 3)"""
        sigmas = sigma_steps(steps, self._schedule(model))
        shape = (num_samples, model.manifest.horizon, 3)
        with self._sampling():
            sampler = model.manifest.sampler
            x = sample(
                self._denoiser(model, enc.features, enc.key),
                cond,
                shape,
                sigmas,
                rng,
                sampler.solver_for(steps),
                start,
            )
        if not np.isfinite(x).all(axis=(1, 2)).any():
            raise InvalidError("the model gave no finite sample: the request's values are out of its range")
        return x

    def _start_samples(self, m, enc, scan_n, num_samples, steps, rng) -> tuple[np.ndarray, np.ndarray]:
        """A localizer's samples and which are usable (not in an obstacle).  # (B, 3), (B,)"""
        x = self._sample(m, enc, self._cond(m, scan_n, None, num_samples), num_samples, steps, rng)
        return x[:, 0], ~path_collides_raster(x[:, :1], enc.raster)
