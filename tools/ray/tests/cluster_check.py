"""The cluster half of `tests/tests/ray_cluster.rs` (run there inside `unshare --net`).

In a network namespace of its own (only loopback exists, so nothing Ray or hpsg opens is
reachable from outside): starts a 2-node `ray.cluster_utils.Cluster`, runs the driver over
the given seeds as shards of one episode into OUT/split, then again into OUT/killed while a
watcher SIGKILLs the `hpsg sim` of one shard mid-run. The Rust test compares both merged
reports with a single-process run. Writes OUT/check.json: interfaces, nodes, the kill.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import signal
import threading
import time
from pathlib import Path

os.environ["RAY_USAGE_STATS_ENABLED"] = "0"

from hpsg_ray import cli, netns  # noqa: E402
from hpsg_ray.local import alive_nodes, local_cluster  # noqa: E402
from procs import children, has_pair, processes  # noqa: E402


def sim_processes(seed: int) -> list[int]:
    """Pids of `hpsg sim` runs whose first seed is `seed`."""
    return processes(lambda a: len(a) > 2 and a[0].endswith("hpsg") and a[1] == "sim" and has_pair(a, "--seed", str(seed)))


def kill_mid_run(seed: int, record: dict, stop: threading.Event) -> None:
    """SIGKILL the first `hpsg sim` of `seed` once its twin runs, i.e. mid-run.

    Keyed on the run's own progress (its `hpsg-twin` child exists), not on a delay: an
    episode takes 2 s on one machine and 10 s on another, and a fixed delay once let the
    shard finish before the kill (CI, stop 28).
    """
    while not stop.is_set():
        for pid in sim_processes(seed):
            twins = children(pid)
            if twins and Path(f"/proc/{pid}").exists():
                os.kill(pid, signal.SIGKILL)
                record.update({"killed_pid": pid, "seed": seed, "twin_pids": twins})
                return
        time.sleep(0.02)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--hpsg", required=True)
    p.add_argument("--model", required=True)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--seed", type=int, default=21)
    p.add_argument("--kill-seed", type=int, required=True)
    p.add_argument("sim_args", nargs=argparse.REMAINDER)
    a = p.parse_args()
    check = {"interfaces": netns.interfaces()}
    with local_cluster(nodes=2, cpus_per_node=1) as cluster:
        common = [
            "eval", "--address", cluster.address, "--hpsg", a.hpsg, "--model", a.model,
            "--episodes", str(a.episodes), "--seed", str(a.seed), "--shard-size", "1", "--cpus-per-shard", "1",
        ]
        check["split_rc"] = cli.main([*common, "--out", str(a.out / "split"), *a.sim_args])
        kill: dict = {}
        stop = threading.Event()
        watcher = threading.Thread(target=kill_mid_run, args=(a.kill_seed, kill, stop), daemon=True)
        watcher.start()
        check["killed_rc"] = cli.main([*common, "--out", str(a.out / "killed"), *a.sim_args])
        stop.set()
        check["kill"] = kill
        check["nodes"] = alive_nodes()
        # A third node whose hpsg answers another version: the driver refuses the cluster.
        cluster.add_node(num_cpus=1, env_vars={"HPSG_TEST_OTHER_BUILD": "1"})
        cluster.wait_for_nodes()
        wrapper = a.out / "hpsg-wrapper"
        wrapper.write_text(
            "#!/bin/sh\n"
            'if [ -n "$HPSG_TEST_OTHER_BUILD" ] && [ "$1" = --version ]; then echo "hpsg 0.0.0 (other)"; exit 0; fi\n'
            f'exec {a.hpsg} "$@"\n'
        )
        wrapper.chmod(0o755)
        refused = [*common, "--out", str(a.out / "refused")]
        refused[refused.index("--hpsg") + 1] = str(wrapper)
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            check["refused_rc"] = cli.main(refused)
        check["refused_message"] = err.getvalue()
    (a.out / "check.json").write_text(json.dumps(check, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
