"""One server process: both APIs on one engine, started and stopped together.

The engine loads in the background (REST /healthz answers at once; /readyz and the gRPC health
service turn ready when a model is loaded). SIGTERM/SIGINT: uvicorn stops accepting and lets
in-flight requests finish, then gRPC gets `grace` seconds for its in-flight calls, then the engine
closes.
"""

import logging
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path

import grpc
import uvicorn
from diffnav_server.auth import TokenCheck, read_token, warn_if_open
from diffnav_server.grpc_service import create_grpc_server, mark_serving
from diffnav_server.metrics import Metrics
from diffnav_server.rest import create_app
from diffnav_server.service import Limits, Service

log = logging.getLogger("diffnav.server")


@dataclass(frozen=True)
class ServerConfig:
    """Everything `diffnav serve` takes."""

    host: str = "127.0.0.1"  # both APIs bind here (loopback unless told otherwise)
    http_port: int = 8000  # REST
    grpc_port: int = 50051  # gRPC
    models_dir: Path | None = None  # model bundles (NAME/manifest.json); None: the bundled models/
    data_dir: Path = Path("data")  # posted maps, kept across restarts
    session_ttl: float = 300.0  # seconds an idle replanning session lives
    max_sessions: int = 1024  # open replanning sessions at most (429 beyond)
    max_samples: int = 1024  # samples per localize/plan request (422 beyond)
    max_steps: int = 100  # denoising steps per request (422 beyond)
    grpc_workers: int = 128  # gRPC threads: open Replan streams + unary calls in flight
    grace: float = 10.0  # seconds in-flight gRPC calls get on shutdown
    limits: Limits = field(default_factory=Limits)  # per-request limits, shared by both transports
    auth_token_file: Path | None = None  # the Bearer token both APIs require (None: open to all)
    tls_cert: Path | None = None  # PEM certificate (chain) both APIs serve TLS with, with tls_key
    tls_key: Path | None = None  # its PEM private key
    replicas: int | None = None  # None: the engine in this process; N: N Ray Serve replicas
    ray_address: str | None = None  # with replicas: join this Ray cluster (None: start a local one)
    replica_cpus: float = 1.0  # CPUs (and graph threads) each replica takes
    attach: bool = False  # with ray_address: use the replicas deployed already (replica.app), deploy none


def load_engine(config: ServerConfig):
    from diffnav_server.engine import Engine

    config.data_dir.mkdir(parents=True, exist_ok=True)
    return Engine.from_dirs(config.models_dir, config.data_dir, **engine_limits(config))


def engine_limits(config: ServerConfig) -> dict:
    """The engine limits the server's options set (one process or each replica alike)."""
    return {
        "session_idle_s": config.session_ttl,
        "max_sessions": config.max_sessions,
        "max_samples": config.max_samples,
        "max_steps": config.max_steps,
    }


def start_replicas(config: ServerConfig):
    """The engine as `config.replicas` Ray Serve replicas (Ray is imported only here)."""
    from diffnav_server.cluster.launch import start_cluster

    config.data_dir.mkdir(parents=True, exist_ok=True)
    return start_cluster(
        config.models_dir,
        config.data_dir,
        config.replicas,
        config.ray_address,
        config.replica_cpus,
        attach=config.attach,
        **engine_limits(config),
    )


def grpc_credentials(config: ServerConfig) -> grpc.ServerCredentials | None:
    if config.tls_cert is None:
        return None
    return grpc.ssl_server_credentials([(config.tls_key.read_bytes(), config.tls_cert.read_bytes())])


def run(config: ServerConfig) -> None:
    """Serve until SIGTERM/SIGINT."""
    if (config.tls_cert is None) != (config.tls_key is None):
        raise ValueError("--tls-cert and --tls-key go together")
    token = None if config.auth_token_file is None else read_token(config.auth_token_file)
    access = None if token is None else TokenCheck(token)
    warn_if_open(config.host, token)
    if config.replicas is not None and config.replicas < 1:
        raise ValueError("--replicas must be at least 1")
    if config.attach and config.ray_address is None:
        raise ValueError("--attach joins replicas on a running cluster: it needs --ray-address")
    engine = load_engine if config.replicas is None else start_replicas
    if config.replicas is not None:  # Ray must start on the main thread; the replicas deploy in the loader
        try:
            from diffnav_server.cluster.launch import connect
        except ImportError as e:
            raise SystemExit(f"--replicas needs the `ray` extra (pip install -e '.[ray]'): {e}") from None

        connect(config.ray_address, config.replicas, config.replica_cpus)
    service = Service(lambda: engine(config), config.limits)
    metrics = Metrics(service.stats)
    grpc_server, health_servicer, grpc_port = create_grpc_server(
        service,
        metrics,
        f"{config.host}:{config.grpc_port}",
        config.grpc_workers,
        config.limits.max_body_bytes,
        access,
        grpc_credentials(config),
    )
    grpc_server.start()
    service.start()

    def report_ready():
        mark_serving(health_servicer, service.wait_loaded())

    threading.Thread(target=report_ready, name="health", daemon=True).start()
    http = uvicorn.Server(
        uvicorn.Config(
            create_app(service, metrics, access),
            host=config.host,
            port=config.http_port,
            workers=1,
            log_config=None,
            access_log=False,
            timeout_graceful_shutdown=config.grace,
            limit_concurrency=None,
            h11_max_incomplete_event_size=None,
            ssl_certfile=config.tls_cert,
            ssl_keyfile=config.tls_key,
        )
    )
    log.info(
        "serving",
        extra={
            "http": f"{'http' if config.tls_cert is None else 'https'}://{config.host}:{config.http_port}",
            "grpc": f"{config.host}:{grpc_port}",
            "models_dir": str(config.models_dir),
            "data_dir": str(config.data_dir),
        },
    )

    # uvicorn handles SIGTERM/SIGINT while it serves and re-raises them once it has drained; this
    # handler receives them then (and any that come before uvicorn starts), so gRPC still drains.
    def request_stop(signum, frame):
        http.should_exit = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, request_stop)
    try:
        http.run()
    finally:
        mark_serving(health_servicer, False)
        grpc_server.stop(config.grace).wait()
        service.close()
        if config.replicas is not None:  # also when stopped before the replicas were deployed
            from diffnav_server.cluster.launch import disconnect

            disconnect()
        log.info("stopped")
