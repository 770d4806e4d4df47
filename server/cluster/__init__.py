"""The engine as N Ray Serve replicas behind the project's own REST and gRPC front.

Why this shape: Ray Serve's gRPC proxy has no bidirectional streams (the contract's `Replan`),
so the REST app and gRPC server of a plain `diffnav serve` stay the front, and their `Service`
talks to a `RemoteEngine` (remote_engine.py) with the engine's methods, which calls the replicas
(replica.py) through a deployment handle: map requests multiplexed by map id (a map's requests go
to replicas that already hold its encoding), session state kept by the front and sent with each
replan (any replica resumes any session). launch.py starts or joins Ray and deploys the replicas.

Nothing here is imported by a plain `diffnav serve`: only `--replicas` loads Ray.
"""
