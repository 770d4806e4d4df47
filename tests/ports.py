"""Free loopback ports for the servers the tests start."""

import socket
from contextlib import ExitStack


def free_ports(count: int) -> list[int]:
    """`count` distinct free ports: each socket stays bound until all are picked (one bound and
    closed at a time, the kernel may hand out the same port twice: a server's REST and gRPC ports
    once collided that way, "address already in use")."""
    with ExitStack() as stack:
        sockets = [stack.enter_context(socket.socket()) for _ in range(count)]
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]
