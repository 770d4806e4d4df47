"""The engine's limits: every size, count and threshold it enforces, in one frozen record.

Its own module because more than the engine reads it: the REST schemas' defaults
(diffnav_server.schemas), the admission gate, and the cluster front and its replicas, which
build the same limits for every process.
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class EngineLimits:
    max_samples: int = 1024  # samples per localize/plan (InvalidError beyond)
    max_steps: int = 100  # denoising steps per request (InvalidError beyond)
    max_map_side: int = 4096  # cells per map side (TooLargeError beyond)
    cache_bytes: int = 256 << 20  # encoded-map cache (features + raster), LRU beyond
    scan_model_bytes: int = 128 << 20  # measurement models of "scan" selection (one per raster), LRU beyond
    clearance_bytes: int = 256 << 20  # posted maps' distance transforms (robot radius, repair), LRU beyond
    native_model_bytes: int = 256 << 20  # real maps' own measurement models (diffnav.metric_scan), LRU beyond
    map_memory_bytes: int = 256 << 20  # decoded stored maps kept in memory, LRU beyond
    max_sessions: int = 256  # open replanning sessions (OverloadedError beyond)
    session_idle_s: float = 300.0  # a session expires after this long without a call
    batching: bool = True  # stack concurrent denoiser calls, group concurrent replans (False: one call each)
    max_batch: int = 1024  # most samples in one stacked denoiser call
    batch_delay_ms: float = 2.0  # longest a denoiser call waits for others to join it
    max_queue: int = 256  # denoiser calls (and replans) waiting at most (OverloadedError beyond)
    replan_workers: int = 2  # replan groups running at once: one in its graph call, one in numpy
    # A warm-started replan falls back to a full plan when its start lands farther than this
    # (normalized units; 0.1 = 5% of the map side, ~3 pixels) from the odometry prediction.
    jump_threshold: float = 0.1
    # A replan keeps tracking while the scan fits its start within this cost (missed rays; a true
    # pose costs ~1-2, one 1 pixel off 3-10, 3 pixels off ~20): beyond, the session relocalizes.
    track_cost: float = 12.0
    # Closer than this to the goal (normalized; 0.35 = 17.5% of the map side, shorter than most
    # of the joint model's training paths) a collision-free straight segment is the path: the
    # model's paths wander at their start there (held-out circles at 0.25 cells per replan: robots
    # circled 0.25-0.3 from the goal for 500 replans with 0.2).
    direct_reach: float = 0.35
    default_selection: str = "posterior"  # the rule of requests that name none
    backend: str = "onnx"  # "onnx" | "torchscript"
    threads: int | None = None  # intra-op threads per graph (None: backends.default_threads())
