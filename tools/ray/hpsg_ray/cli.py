"""``hpsg-ray``: the command line of the driver.

    hpsg-ray eval --address ADDR --model M.onnx --scenario S --episodes N --seed S0 \\
                  --shard-size K --out DIR [--hpsg PATH] [--cpus-per-shard C] \\
                  [--max-tries T] [-- EXTRA hpsg sim ARGS]
    hpsg-ray collect --address ADDR --model M.onnx --scenario S --episodes N \\
                  [--first-episode E0] --seed S --shard-size K --out DIR \\
                  [--hpsg-train PATH] [--calibration C] [--cpus-per-shard C] [--max-tries T]

Exit status: 0 merged; 1 a shard failed on every try (finished shards kept; run again to
resume); 2 bad arguments or a refused cluster (a node's binaries differ).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from . import executor
from .jobs import PREFS_DB, collect_job, eval_job
from .shards import split, split_episodes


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
    e.add_argument(
        "--only", action="append", default=[], metavar="SHARD",
        help="run and merge only this shard of the split (repeatable; e.g. seeds-1025-1049: hpsg-train's chunks not yet done)",
    )
    e.add_argument(
        "--pictures", action="store_true",
        help="bring each attempt's pictures back with the reports (default: none are drawn, only reports travel)",
    )
    e.add_argument("sim_args", nargs=argparse.REMAINDER, help="after `--`: more `hpsg sim` arguments")
    c = sub.add_parser("collect", help="a preference collection as shards of episodes, merged into one database")
    c.add_argument("--address", required=True, help="Ray cluster address (HOST:PORT of the head, or 'auto')")
    c.add_argument("--model", required=True, type=Path, help="ONNX policy; the same path on every node")
    c.add_argument("--scenario", default="blocks10", help="hpsg-train collect --scenario (default blocks10)")
    c.add_argument("--episodes", required=True, type=int, help="episodes to collect, each played to its end")
    c.add_argument("--first-episode", type=int, default=0, help="index of the first episode (default 0)")
    c.add_argument("--seed", required=True, type=int, help="the collection's seed (episodes are seeded by it and their index)")
    c.add_argument("--shard-size", required=True, type=int, help="episodes per shard")
    c.add_argument("--out", required=True, type=Path, help="folder: OUT/prefs.sqlite (+ .pictures), OUT/shards/")
    c.add_argument("--hpsg-train", default=None, help="hpsg-train binary, the same path on every node (default: on PATH)")
    c.add_argument("--calibration", type=Path, default=Path("calib/cells/sim.toml"), help="the sim cell's calibration")
    c.add_argument("--cpus-per-shard", type=float, default=1.0, help="Ray CPUs reserved per shard (one process: 1)")
    c.add_argument("--max-tries", type=int, default=3, help="tries per shard before the collection fails")
    return p


class Refused(Exception):
    """Arguments or a cluster the driver will not run: exit 2, the message on stderr."""


def _binary(given: str | None, name: str, flag: str) -> str:
    found = given or shutil.which(name)
    if not found:
        raise Refused(f"no {name} on PATH; pass {flag} /shared/path/to/{name}")
    return str(Path(found).resolve())


def _file(flag: str, path: Path) -> Path:
    path = path.resolve()
    if not path.is_file():
        raise Refused(f"{flag} {path}: no such file (it must exist at this path on every node)")
    return path


def _checked_split(make, *args):
    try:
        return make(*args)
    except ValueError as e:
        raise Refused(str(e)) from None


def _check_tries(max_tries: int) -> None:
    if max_tries < 1:
        raise Refused("--max-tries must be at least 1")


def _twin_beside(hpsg: str) -> str | None:
    """The hpsg-twin that ``hpsg sim`` starts: beside it, or one folder up (controller/src/cli/sim.rs)."""
    for candidate in (Path(hpsg).parent / "hpsg-twin", Path(hpsg).parent.parent / "hpsg-twin"):
        if candidate.is_file():
            return str(candidate)
    return None


def _connect_and_check(address: str, binaries: list[tuple[str, bool]], cpus_per_shard: float) -> tuple[list[dict], dict]:
    executor.connect(address)
    try:
        executor.check_room(cpus_per_shard)
        return executor.check_nodes(binaries)
    except executor.NodeRefused as e:
        raise Refused(str(e)) from None


def _run_and_record(a: argparse.Namespace, jobs: list, checked: tuple[list[dict], dict], plan: dict) -> dict | None:
    """Runs the shards; writes ``OUT/ray.json`` (the plan, the binaries, the nodes, the wall
    time, the retries) and returns the run's stats, or None when a shard failed on every try."""
    nodes, identities = checked
    said = ", ".join(sorted({i["version"] or i["sha256"][:12] for i in identities.values()}))
    print(f"[hpsg-ray] {len(nodes)} node(s) run {said}; {len(jobs)} shard(s) of up to {a.shard_size} episodes", flush=True)
    started = time.monotonic()
    try:
        stats = executor.run_shards(jobs, a.out, a.cpus_per_shard, a.max_tries)
    except executor.ShardFailed as e:
        executor.eprint(f"error: {e}")
        return None
    wall_s = time.monotonic() - started
    record = {**plan, "version": 1, "binaries": identities, "nodes": nodes, "wall_s": wall_s, **stats}
    (a.out / "ray.json").write_text(json.dumps(record, indent=2) + "\n")
    print(f"[hpsg-ray] {a.episodes} episodes in {wall_s:.1f} s on {len(nodes)} node(s), {stats['retries']} retried tries", flush=True)
    return stats


def _eval(a: argparse.Namespace) -> int:
    hpsg = _binary(a.hpsg, "hpsg", "--hpsg")
    model = _file("--model", a.model)
    shards = _checked_split(split, a.episodes, a.seed, a.shard_size)
    if a.only:
        unknown = sorted(set(a.only) - {s.name for s in shards})
        if unknown:
            raise Refused(f"--only {', '.join(unknown)}: not shards of this split ({shards[0].name}, ...)")
        shards = [s for s in shards if s.name in a.only]
    _check_tries(a.max_tries)
    extra = [x for x in a.sim_args if x != "--"]
    for reserved in ("--episodes", "--seed", "--out", "--model", "--scenario", "--pictures"):
        if reserved in extra:
            raise Refused(f"{reserved} is the driver's to set, not an extra hpsg sim argument")
    sim_args = ["--model", str(model), "--scenario", a.scenario, *extra]
    if not a.pictures and "--no-pictures" not in extra:
        sim_args.append("--no-pictures")  # with --pictures, hpsg sim draws them and they travel back
    a.out.mkdir(parents=True, exist_ok=True)
    # hpsg sim starts the twin from its own folder: a node with another twin would differ.
    twin = _twin_beside(hpsg)
    checked = _connect_and_check(a.address, [(hpsg, True)] + ([(twin, False)] if twin else []), a.cpus_per_shard)
    version = checked[1][hpsg]["version"]
    jobs = [eval_job(hpsg, sim_args, shard, pictures=a.pictures) for shard in shards]
    plan = {
        "format": "hpsg-ray-eval",
        "hpsg": version,
        "model": str(model),
        "scenario": a.scenario,
        "episodes": a.episodes,
        "first_seed": a.seed,
        "shard_size": a.shard_size,
        "only": a.only,
        "sim_args": sim_args,
    }
    if _run_and_record(a, jobs, checked, plan) is None:
        return 1
    dirs = [str(a.out / "shards" / s.name) for s in shards]
    print(executor.run_checked([hpsg, "report", "merge", "--out", str(a.out), *dirs], "hpsg report merge"), flush=True)
    return 0


def _collect(a: argparse.Namespace) -> int:
    train = _binary(a.hpsg_train, "hpsg-train", "--hpsg-train")
    model, calibration = _file("--model", a.model), _file("--calibration", a.calibration)
    ranges = _checked_split(split_episodes, a.episodes, a.first_episode, a.shard_size)
    _check_tries(a.max_tries)
    collect_args = [
        "--model", str(model), "--scenario", a.scenario, "--seed", str(a.seed), "--calibration", str(calibration),
    ]
    a.out.mkdir(parents=True, exist_ok=True)
    checked = _connect_and_check(a.address, [(train, True)], a.cpus_per_shard)
    jobs = [collect_job(train, collect_args, r) for r in ranges]
    plan = {
        "format": "hpsg-ray-collect",
        "model": str(model),
        "scenario": a.scenario,
        "seed": a.seed,
        "first_episode": a.first_episode,
        "episodes": a.episodes,
        "shard_size": a.shard_size,
        "collect_args": collect_args,
    }
    if _run_and_record(a, jobs, checked, plan) is None:
        return 1
    dbs = [str(a.out / "shards" / r.name / PREFS_DB) for r in ranges]
    merged = a.out / PREFS_DB
    print(executor.run_checked([train, "prefs", "merge", "--into", str(merged), *dbs], "hpsg-train prefs merge"), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        if a.command == "eval":
            return _eval(a)
        if a.command == "collect":
            return _collect(a)
    except Refused as e:
        executor.eprint(f"error: {e}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
