"""Start (or join) Ray, deploy N engine replicas, and take it all down again.

Without an address a local Ray instance is started for this process (no dashboard, a small object
store: requests and answers are small) and shut down with it: `ray.shutdown()` stops every process
it started (GCS, raylet, workers). With an address the replicas join that cluster, and on shutdown
only this server's application and directory actor are removed; the cluster stays.
Serve's own HTTP proxy is disabled: the project's REST and gRPC front keeps the ports.
"""

import logging
import os
from pathlib import Path

import ray
from diffnav_server.cluster.directory import directory
from diffnav_server.cluster.remote_engine import RemoteEngine
from diffnav_server.cluster.replica import ReplicaConfig, deployment
from diffnav_server.engine.limits import EngineLimits
from ray import serve

log = logging.getLogger("diffnav.cluster")

APP = "diffnav"
LOCAL_OBJECT_STORE_BYTES = 256 << 20


def connect(ray_address: str | None, replicas: int, replica_cpus: float = 1.0) -> bool:
    """Join the Ray cluster at `ray_address`, or start a local instance with room for the replicas.
    -> whether the instance is local (ours to stop). Call it on the main thread: Ray initialized
    on another thread cannot answer `ray.get` from any other thread."""
    local = ray_address is None
    ray.init(
        address="local" if local else ray_address,  # "local": a new instance, never one found running
        namespace="diffnav",
        include_dashboard=False if local else None,
        num_cpus=max(os.cpu_count() or 1, int(replicas * replica_cpus + 0.999)) if local else None,
        object_store_memory=LOCAL_OBJECT_STORE_BYTES if local else None,
        log_to_driver=False,
        configure_logging=False,
    )
    # Ray builds its serializers (importing pydantic.v1) on first use; done here, on the main thread,
    # not in the loader thread while request threads import the same modules (a KeyError 1 in ~8).
    ray.get(ray.put(None))
    return local


def disconnect() -> None:
    """Leave Ray; a local instance stops with every process it started (idempotent)."""
    ray.shutdown()


def start_cluster(
    models_dir: Path | None,
    data_dir: Path,
    replicas: int,
    ray_address: str | None = None,
    replica_cpus: float = 1.0,
    app_name: str = APP,
    attach: bool = False,
    **engine_limits,
) -> RemoteEngine:
    """Deploy `replicas` engines (each with `replica_cpus` CPUs and as many graph threads) and
    return the front's engine. `engine_limits`: EngineLimits fields, the same for every replica.
    Connects first (`connect`) unless this process is connected already. With `attach` the
    application `app_name` is deployed already (replica.app, e.g. by KubeRay): use it as it is."""
    local = connect(ray_address, replicas, replica_cpus) if not ray.is_initialized() else ray_address is None
    name = f"{app_name}-replicas"
    directory_actor = directory(name)
    limits = {"threads": max(1, int(replica_cpus)), **engine_limits}
    if attach:
        handle = serve.get_app_handle(app_name)
        log.info("attached to the replicas", extra={"app": app_name, "ray": ray_address})
    else:
        serve.start(proxy_location="Disabled")
        config = ReplicaConfig(models_dir, Path(data_dir).resolve(), limits, name)
        handle = serve.run(deployment(replicas, replica_cpus).bind(config), name=app_name, route_prefix=None)
        log.info("replicas deployed", extra={"replicas": replicas, "ray": ray_address or "local"})

    def stop() -> None:
        try:
            if attach:
                pass  # the application is someone else's
            elif local:
                serve.shutdown()
            else:
                serve.delete(app_name)
                ray.kill(directory_actor)
        finally:
            ray.shutdown()

    known = {f for f in EngineLimits.__dataclass_fields__}
    front_limits = EngineLimits(**{k: v for k, v in limits.items() if k in known})
    return RemoteEngine(handle, directory_actor, front_limits, on_close=stop)
