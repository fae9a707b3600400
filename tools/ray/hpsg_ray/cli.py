"""``hpsg-ray``: the command line of the driver.

    hpsg-ray eval --address ADDR --model M.onnx --scenario S --episodes N --seed S0 \\
                  --shard-size K --out DIR [--hpsg PATH] [--cpus-per-shard C] \\
                  [--max-tries T] [-- EXTRA hpsg sim ARGS]

Exit status: 0 merged; 1 a shard failed on every try (finished shards kept; run again to
resume); 2 bad arguments or a refused cluster (a node's hpsg differs).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from . import executor
from .shards import split


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hpsg-ray", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("eval", help="an evaluation as seeded shards of `hpsg sim`, merged into one report")
    e.add_argument("--address", required=True, help="Ray cluster address (HOST:PORT of the head, or 'auto')")
    e.add_argument("--model", required=True, type=Path, help="ONNX policy; the same path on every node")
    e.add_argument("--scenario", default="blocks10", help="hpsg sim --scenario (default blocks10)")
    e.add_argument("--episodes", required=True, type=int)
    e.add_argument("--seed", required=True, type=int, help="seed of the first episode; episode i has seed S0+i")
    e.add_argument("--shard-size", required=True, type=int, help="episodes per shard")
    e.add_argument("--out", required=True, type=Path)
    e.add_argument("--hpsg", default=None, help="hpsg binary, the same path on every node (default: `hpsg` on PATH)")
    e.add_argument("--cpus-per-shard", type=float, default=2.0, help="Ray CPUs reserved per shard (controller + twin: 2)")
    e.add_argument("--max-tries", type=int, default=3, help="tries per shard before the evaluation fails")
    e.add_argument("sim_args", nargs=argparse.REMAINDER, help="after `--`: more `hpsg sim` arguments")
    return p


def _eval(a: argparse.Namespace) -> int:
    hpsg = a.hpsg or shutil.which("hpsg")
    if not hpsg:
        executor.eprint("error: no hpsg on PATH; pass --hpsg /shared/path/to/hpsg")
        return 2
    hpsg = str(Path(hpsg).resolve())
    model = a.model.resolve()
    if not model.is_file():
        executor.eprint(f"error: --model {model}: no such file (it must exist at this path on every node)")
        return 2
    try:
        shards = split(a.episodes, a.seed, a.shard_size)
    except ValueError as e:
        executor.eprint(f"error: {e}")
        return 2
    if a.max_tries < 1:
        executor.eprint("error: --max-tries must be at least 1")
        return 2
    extra = [x for x in a.sim_args if x != "--"]
    for reserved in ("--episodes", "--seed", "--out", "--model", "--scenario"):
        if reserved in extra:
            executor.eprint(f"error: {reserved} is the driver's to set, not an extra hpsg sim argument")
            return 2
    sim_args = ["--model", str(model), "--scenario", a.scenario, *extra]
    if "--pictures" in extra:  # a shared output path: keep the pictures
        sim_args.remove("--pictures")
    elif "--no-pictures" not in extra:
        sim_args.append("--no-pictures")  # pictures would stay on the workers; reports travel
    a.out.mkdir(parents=True, exist_ok=True)
    version = executor.binary_version(hpsg)
    executor.connect(a.address)
    try:
        nodes = executor.check_nodes(hpsg, version)
    except executor.NodeRefused as e:
        executor.eprint(f"error: {e}")
        return 2
    print(f"[hpsg-ray] {len(nodes)} node(s) run {version}; {len(shards)} shard(s) of up to {a.shard_size} episodes", flush=True)
    started = time.monotonic()
    try:
        stats = executor.run_shards(hpsg, sim_args, shards, a.out, a.cpus_per_shard, a.max_tries)
    except executor.ShardFailed as e:
        executor.eprint(f"error: {e}")
        return 1
    wall_s = time.monotonic() - started
    plan = {
        "format": "hpsg-ray-eval",
        "version": 1,
        "hpsg": version,
        "model": str(model),
        "scenario": a.scenario,
        "episodes": a.episodes,
        "first_seed": a.seed,
        "shard_size": a.shard_size,
        "sim_args": sim_args,
        "nodes": nodes,
        "wall_s": wall_s,
        **stats,
    }
    (a.out / "ray.json").write_text(json.dumps(plan, indent=2) + "\n")
    print(executor.merge(hpsg, a.out, shards), flush=True)
    print(f"[hpsg-ray] {a.episodes} episodes in {wall_s:.1f} s on {len(nodes)} node(s), {stats['retries']} retried tries", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    if a.command == "eval":
        return _eval(a)
    return 2


if __name__ == "__main__":
    sys.exit(main())
