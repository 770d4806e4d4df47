"""Where the replicas say who and where they are: one small named actor, for `GET /v1/cluster`.

Why an actor: a deployment handle reaches *a* replica, never each one, so the front cannot ask
them itself. Each replica reports its entry (id, pid, node, maps cached) and engine counters every
`replica.REPORT_S`; an entry older than `max_age` is a replica that died (a `kill -9` vanishes
from the list within about a second, and its replacement appears under a new id).
"""

import time

import ray

DIRECTORY_NAMESPACE = "diffnav"


@ray.remote(num_cpus=0)
class ReplicaDirectory:
    def __init__(self):
        self._entries: dict[str, tuple[float, dict, dict]] = {}  # id -> (reported at, entry, stats)

    def report(self, entry: dict, stats: dict) -> None:
        self._entries[entry["id"]] = (time.monotonic(), entry, stats)

    def snapshot(self, max_age: float = 1.5) -> list[tuple[dict, dict]]:
        """The live replicas' (entry, engine stats), oldest reporter first; the stale ones dropped."""
        now = time.monotonic()
        for rid in [r for r, (t, _, _) in self._entries.items() if now - t > max_age]:
            del self._entries[rid]
        return [
            (entry, stats) for _, entry, stats in sorted(self._entries.values(), key=lambda v: v[1]["id"])
        ]


def directory(name: str):
    """The directory actor `name`, created unless it runs already (by the front, or by the first
    replica of an application deployed without one). Detached: it outlives whichever process
    created it; the front that deployed the replicas removes it with them."""
    return ReplicaDirectory.options(
        name=name, namespace=DIRECTORY_NAMESPACE, get_if_exists=True, lifetime="detached"
    ).remote()
