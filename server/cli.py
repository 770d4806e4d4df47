"""`diffnav serve`: the REST and gRPC APIs in one process (also `python -m diffnav_server.cli`).

Imports stay inside the command so `diffnav --help` never loads the server stack.
"""

from pathlib import Path
from typing import Annotated

import typer

DEFAULT_DATA_DIR = Path.home() / ".local" / "share" / "diffnav"


def serve_command(
    host: Annotated[str, typer.Option(help="Address both APIs bind to.")] = "127.0.0.1",
    http_port: Annotated[int, typer.Option(help="REST port.")] = 8000,
    grpc_port: Annotated[int, typer.Option(help="gRPC port.")] = 50051,
    data_dir: Annotated[
        Path, typer.Option(help="Where posted maps are kept across restarts.")
    ] = DEFAULT_DATA_DIR,
    models_dir: Annotated[
        Path | None, typer.Option(help="Directory of model bundles (default: the bundled models/).")
    ] = None,
    session_ttl: Annotated[float, typer.Option(help="Seconds an idle replanning session lives.")] = 300.0,
    max_sessions: Annotated[int, typer.Option(help="Open replanning sessions at most.")] = 1024,
    max_samples: Annotated[int, typer.Option(help="Samples per request at most.")] = 1024,
    max_steps: Annotated[int, typer.Option(help="Denoising steps per request at most.")] = 100,
    max_body_mb: Annotated[float, typer.Option(help="Request body size limit in MiB.")] = 96.0,
    max_in_flight: Annotated[int, typer.Option(help="Requests in the engine at once; more get 429.")] = 64,
    max_queue_ms: Annotated[
        float, typer.Option(help="Longest a localize/plan may wait to start; past it a 503 at once.")
    ] = 2000.0,
    grpc_workers: Annotated[int, typer.Option(help="gRPC threads (open streams + unary calls).")] = 128,
    grace: Annotated[float, typer.Option(help="Seconds in-flight requests get on shutdown.")] = 10.0,
    log_level: Annotated[str, typer.Option(help="debug, info, warning or error.")] = "info",
    auth_token_file: Annotated[
        Path | None, typer.Option(help="File holding the Bearer token both APIs require (health stays open).")
    ] = None,
    tls_cert: Annotated[Path | None, typer.Option(help="PEM certificate: both APIs serve TLS.")] = None,
    tls_key: Annotated[Path | None, typer.Option(help="PEM private key of --tls-cert.")] = None,
    replicas: Annotated[
        int | None,
        typer.Option(help="Serve the engine as N Ray Serve replicas (the `ray` extra); unset: one process."),
    ] = None,
    ray_address: Annotated[
        str | None, typer.Option(help="With --replicas: join this Ray cluster (unset: start a local one).")
    ] = None,
    replica_cpus: Annotated[float, typer.Option(help="With --replicas: CPUs each replica takes.")] = 1.0,
    attach: Annotated[
        bool,
        typer.Option(help="With --ray-address: use the replicas deployed already (KubeRay), deploy none."),
    ] = False,
) -> None:
    """Serve the REST and gRPC APIs on the model bundles in --models-dir (with --replicas: on Ray Serve)."""
    from diffnav_server.app import ServerConfig, run
    from diffnav_server.logging_setup import setup_logging
    from diffnav_server.service import Limits

    setup_logging(log_level)
    limits = Limits(
        max_body_bytes=int(max_body_mb * (1 << 20)), max_in_flight=max_in_flight, max_queue_ms=max_queue_ms
    )
    run(
        ServerConfig(
            host=host,
            http_port=http_port,
            grpc_port=grpc_port,
            models_dir=models_dir,
            data_dir=data_dir,
            session_ttl=session_ttl,
            max_sessions=max_sessions,
            max_samples=max_samples,
            max_steps=max_steps,
            grpc_workers=grpc_workers,
            grace=grace,
            limits=limits,
            auth_token_file=auth_token_file,
            tls_cert=tls_cert,
            tls_key=tls_key,
            replicas=replicas,
            ray_address=ray_address,
            replica_cpus=replica_cpus,
            attach=attach,
        )
    )


if __name__ == "__main__":
    typer.run(serve_command)
