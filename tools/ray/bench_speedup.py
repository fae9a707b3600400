"""Speed-up of an evaluation on a local Ray cluster over one `hpsg sim` process.

    unshare --net -- .deps/ray-venv/bin/python tools/ray/bench_speedup.py \\
        --hpsg target/release/hpsg --model models/shipped/hpsg-binary-blocks10.onnx \\
        --episodes 6 --seed 21 --nodes 2 --cpus-per-node 1 --shard-size 3 --out runs/ray-speedup

Runs the local evaluation first, then the same seeds through `hpsg-ray eval` on a
`ray.cluster_utils.Cluster` of `--nodes` nodes started here (cluster start-up is not timed;
the driver's connect, version check, shards and merge are). Checks that both reports have
the same summary, and writes `OUT/speedup.json`. On one machine the nodes share its cores,
so this measures what the driver costs and what parallel shards gain on these cores, not
what a cluster of machines gains. Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
sys.path.insert(0, str(Path(__file__).resolve().parent))

from hpsg_ray import cli  # noqa: E402
from hpsg_ray.local import local_cluster  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--hpsg", required=True)
    p.add_argument("--model", required=True)
    p.add_argument("--scenario", default="blocks10")
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--seed", type=int, default=21)
    p.add_argument("--nodes", type=int, default=2)
    p.add_argument("--cpus-per-node", type=int, default=1)
    p.add_argument("--shard-size", type=int, default=3)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("sim_args", nargs=argparse.REMAINDER)
    a = p.parse_args()
    extra = [x for x in a.sim_args if x != "--"]
    a.out.mkdir(parents=True, exist_ok=True)
    local_dir = a.out / "local"
    started = time.monotonic()
    subprocess.run(
        [a.hpsg, "sim", "--episodes", str(a.episodes), "--seed", str(a.seed), "--scenario", a.scenario,
         "--model", a.model, "--no-pictures", *extra, "--out", str(local_dir)],
        check=True, capture_output=True,
    )
    local_s = time.monotonic() - started
    with local_cluster(a.nodes, a.cpus_per_node) as cluster:
        started = time.monotonic()
        rc = cli.main([
            "eval", "--address", cluster.address, "--hpsg", a.hpsg, "--model", a.model, "--scenario", a.scenario,
            "--episodes", str(a.episodes), "--seed", str(a.seed), "--shard-size", str(a.shard_size),
            "--cpus-per-shard", str(a.cpus_per_node), "--out", str(a.out / "ray"), "--", *extra,
        ])
        ray_s = time.monotonic() - started
    if rc != 0:
        print(f"hpsg-ray eval exited {rc}", file=sys.stderr)
        return 1
    local = json.loads((local_dir / "report.json").read_text())["summary"]
    merged = json.loads((a.out / "ray" / "report.json").read_text())["summary"]
    result = {
        "episodes": a.episodes, "scenario": a.scenario, "nodes": a.nodes, "cpus_per_node": a.cpus_per_node,
        "shard_size": a.shard_size, "cores": os.cpu_count(), "local_s": round(local_s, 1), "ray_s": round(ray_s, 1),
        "speedup": round(local_s / ray_s, 2), "same_summary": local == merged, "sim_args": extra,
    }
    (a.out / "speedup.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    return 0 if result["same_summary"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
