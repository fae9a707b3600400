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




def main(argv: list[str] | None = None) -> int:
    """``python -m hpsg_ray.local [--nodes N] [--cpus-per-node C] -- COMMAND...``: runs
    COMMAND (``{address}`` in it replaced by the cluster's address) against a local cluster
    started for it, then stops the cluster; exits with COMMAND's status. For trying the Ray
    executor on one machine, and for the tests (inside ``unshare --net``)."""
    import argparse
    import signal
    import subprocess
    import sys

    p = argparse.ArgumentParser(prog="python -m hpsg_ray.local", description=main.__doc__)
    p.add_argument("--nodes", type=int, default=2)
    p.add_argument("--cpus-per-node", type=int, default=1)
    p.add_argument("command", nargs=argparse.REMAINDER)
    a = p.parse_args(argv)
    command = a.command[1:] if a.command[:1] == ["--"] else a.command
    if not command:
        p.error("no command after --")
    # A SIGTERM (a test's guard, a session's end) stops the cluster too, not only COMMAND.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    with local_cluster(a.nodes, a.cpus_per_node) as cluster:
        argv = [x.replace("{address}", cluster.address) for x in command]
        print(f"[hpsg-ray local] {a.nodes} node(s) at {cluster.address}: {' '.join(argv)}", file=sys.stderr, flush=True)
        return subprocess.run(argv).returncode


if __name__ == "__main__":
    raise SystemExit(main())
