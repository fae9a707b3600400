"""A Ray cluster of several nodes on this machine (``ray.cluster_utils.Cluster``), for the
tests and the speed-up benchmark; inside ``unshare --net`` it brings loopback up first."""

from __future__ import annotations

import contextlib
import os

from . import netns


@contextlib.contextmanager
def local_cluster(nodes: int, cpus_per_node: int):
    """Yields the started ``Cluster``; shuts it (and this process's Ray client) down after."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if netns.interfaces() == ["lo"]:
        netns.loopback_up()
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": cpus_per_node, "include_dashboard": False})
    try:
        for _ in range(nodes - 1):
            cluster.add_node(num_cpus=cpus_per_node)
        cluster.wait_for_nodes()
        yield cluster
    finally:
        import ray

        ray.shutdown()
        cluster.shutdown()


def alive_nodes() -> int:
    import ray

    return len([n for n in ray.nodes() if n["Alive"]])


