"""The cluster half of `tests/tests/ray_collect.rs` (run there inside `unshare --net`).

Starts a 2-node `ray.cluster_utils.Cluster` on loopback only, runs `hpsg-ray collect` over
the given episodes as shards of one episode into OUT/collect while a watcher SIGKILLs one
shard's `hpsg-train collect` once it has started writing its database, then runs the same
command again (everything is reused; the merge adds nothing). The Rust test compares the
merged database with one local `hpsg-train collect` of the same episodes. Writes
OUT/check.json.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
import time
from pathlib import Path

os.environ["RAY_USAGE_STATS_ENABLED"] = "0"

from hpsg_ray import cli, netns  # noqa: E402
from hpsg_ray.local import alive_nodes, local_cluster  # noqa: E402
from procs import has_pair, processes  # noqa: E402


def collect_processes(first_episode: int) -> list[int]:
    """Pids of `hpsg-train collect` runs of the shard starting at `first_episode`."""
    return processes(
        lambda a: a[0].endswith("hpsg-train") and "collect" in a and has_pair(a, "--first-episode", str(first_episode))
    )


def kill_mid_run(first_episode: int, record: dict, stop: threading.Event) -> None:
    """SIGKILL the shard's collector once its database exists in its working folder."""
    while not stop.is_set():
        for pid in collect_processes(first_episode):
            try:
                started = (Path(os.readlink(f"/proc/{pid}/cwd")) / "prefs.sqlite").exists()
            except OSError:
                continue
            if started:
                os.kill(pid, signal.SIGKILL)
                record.update({"killed_pid": pid, "first_episode": first_episode})
                return
        time.sleep(0.02)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--hpsg-train", required=True)
    p.add_argument("--model", required=True)
    p.add_argument("--calibration", required=True)
    p.add_argument("--scenario", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--kill-episode", type=int, required=True)
    p.add_argument("--out", required=True, type=Path)
    a = p.parse_args()
    check: dict = {"interfaces": netns.interfaces()}
    with local_cluster(nodes=2, cpus_per_node=1) as cluster:
        command = [
            "collect", "--address", cluster.address, "--hpsg-train", a.hpsg_train, "--model", a.model,
            "--calibration", a.calibration, "--scenario", a.scenario, "--seed", str(a.seed),
            "--episodes", str(a.episodes), "--shard-size", "1", "--cpus-per-shard", "1", "--out", str(a.out / "collect"),
        ]
        kill: dict = {}
        stop = threading.Event()
        watcher = threading.Thread(target=kill_mid_run, args=(a.kill_episode, kill, stop), daemon=True)
        watcher.start()
        check["collect_rc"] = cli.main(command)
        stop.set()
        check["kill"] = kill
        check["nodes"] = alive_nodes()
        check["again_rc"] = cli.main(command)
    (a.out / "check.json").write_text(json.dumps(check, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
