"""Shards as Ray tasks: the node version check, the retries, the merge.

Each try of a shard is one Ray task that runs ``hpsg sim`` in a temporary folder on its
node and returns the ``report.json`` bytes (workers need not share a file system with the
driver; the binary and the model must be at the same path on every node, see README). Ray
itself never retries a task (``max_retries=0``): the driver does, so that every try is
recorded. A try fails when ``hpsg sim`` exits non-zero (a crash, a kill, a fault that
stopped the run; exit 2, arguments hpsg refuses, is not retried), when its report lacks some of the shard's episodes, or when Ray loses the
task (its worker or node died). Only a successful try's report is written, once, under
``OUT/shards/<name>/``; a shard folder already there from an earlier invocation is reused,
so an interrupted evaluation resumes.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from .shards import Shard

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
REPORT = "report.json"
SHARD_LOG = "shard.json"  # controller/src/report/merge.rs: SHARD_LOG_FILE
USAGE_ERROR = 2  # hpsg's exit status for arguments it refuses (clap)


class NodeRefused(RuntimeError):
    """A node whose ``hpsg --version`` differs from the driver's (or that has no hpsg)."""


class ShardFailed(RuntimeError):
    """A shard failed on every try."""


def binary_version(hpsg: str) -> str:
    """The first line of ``hpsg --version``."""
    out = subprocess.run([hpsg, "--version"], capture_output=True, text=True, timeout=60)
    if out.returncode != 0:
        raise RuntimeError(f"{hpsg} --version exited {out.returncode}: {out.stderr.strip()}")
    return out.stdout.strip().splitlines()[0]


@ray.remote(num_cpus=0, max_retries=0)
def _node_version(hpsg: str) -> dict:
    try:
        version, error = binary_version(hpsg), None
    except (OSError, RuntimeError, subprocess.TimeoutExpired) as e:
        version, error = None, str(e)
    return {"host": socket.gethostname(), "version": version, "error": error}


def check_nodes(hpsg: str, expected: str) -> list[dict]:
    """Ask every alive node for ``hpsg --version``; raise `NodeRefused` unless all say ``expected``."""
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    refs = [
        _node_version.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(hpsg)
        for n in nodes
    ]
    found = []
    for node, answer in zip(nodes, ray.get(refs, timeout=300)):
        found.append({"node": node["NodeID"], "address": node.get("NodeManagerAddress"), **answer})
    bad = [f for f in found if f["version"] != expected]
    if bad:
        lines = [
            f"  node {b['node'][:12]} ({b['address']}): "
            + (f"{hpsg} --version says {b['version']!r}" if b["version"] else f"no usable {hpsg}: {b['error']}")
            for b in bad
        ]
        raise NodeRefused(
            f"refusing the cluster: the driver's hpsg is {expected!r}, and {len(bad)} of {len(found)} nodes differ:\n"
            + "\n".join(lines)
            + "\nput the same build at the same path on every node (see tools/ray/README.md)"
        )
    return found


def _describe_exit(rc: int) -> str:
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exited {rc}"


@ray.remote(max_retries=0)
def _run_shard(hpsg: str, args: list[str]) -> dict:
    node = ray.get_runtime_context().get_node_id()
    tmp = tempfile.mkdtemp(prefix="hpsg-shard-")
    try:
        started = time.monotonic()
        proc = subprocess.run([hpsg, "sim", *args, "--out", tmp], capture_output=True, text=True)
        report_path = Path(tmp) / REPORT
        report = report_path.read_bytes() if report_path.is_file() else None
        return {
            "node": node,
            "host": socket.gethostname(),
            "rc": proc.returncode,
            "report": report,
            "wall_s": time.monotonic() - started,
            "stderr_tail": proc.stderr[-1500:],
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@dataclass
class Try:
    shard: Shard
    number: int
    failures: list[str] = field(default_factory=list)


def _verdict(shard: Shard, result: dict) -> str | None:
    """Why a try's result is not the shard's outcome, or None when it is."""
    where = f"on node {result['node'][:12]}"
    if result["rc"] != 0:
        lines = [ln for ln in _ANSI.sub("", result["stderr_tail"]).splitlines() if ln.strip()]
        last = next((ln for ln in reversed(lines) if "error" in ln.lower()), lines[-1] if lines else "")
        return f"hpsg sim {_describe_exit(result['rc'])} {where}; its last words: {last.strip()[:300]}"
    if result["report"] is None:
        return f"hpsg sim wrote no report {where}"
    try:
        seeds = [e["seed"] for e in json.loads(result["report"])["episodes"]]
    except (ValueError, KeyError, TypeError) as e:
        return f"unreadable report {where}: {e}"
    want = list(range(shard.first_seed, shard.last_seed + 1))
    if seeds != want:
        return f"report {where} has seeds {seeds}, the shard is {want}"
    return None


def _write_shard(out: Path, t: Try, result: dict) -> None:
    """The shard's folder, complete or absent: written beside and renamed into place."""
    final = out / "shards" / t.shard.name
    tmp = out / "shards" / f".{t.shard.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / REPORT).write_bytes(result["report"])
    log = {"tries": t.number, "node": f"{result['node']} ({result['host']})", "failures": t.failures}
    (tmp / SHARD_LOG).write_text(json.dumps(log, indent=2) + "\n")
    os.replace(tmp, final)


def _done(out: Path, shard: Shard) -> bool:
    d = out / "shards" / shard.name
    return (d / REPORT).is_file() and (d / SHARD_LOG).is_file()


def run_shards(
    hpsg: str,
    sim_args: list[str],
    shards: list[Shard],
    out: Path,
    cpus_per_shard: float,
    max_tries: int,
    log=print,
) -> dict:
    """Run every shard not already in ``out/shards`` until it succeeds or has failed ``max_tries`` times."""
    task = _run_shard.options(num_cpus=cpus_per_shard)
    todo = [s for s in shards if not _done(out, s)]
    reused = len(shards) - len(todo)
    if reused:
        log(f"[hpsg-ray] reusing {reused} finished shard(s) in {out / 'shards'}")
    pending: dict = {}

    def submit(t: Try) -> None:
        pending[task.remote(hpsg, [*sim_args, *t.shard.sim_args()])] = t

    for s in todo:
        submit(Try(s, 1))
    retries = 0
    given_up: list[Try] = []
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        t = pending.pop(ready[0])
        try:
            result = ray.get(ready[0])
            why = _verdict(t.shard, result)
        except ray.exceptions.RayError as e:  # worker or node lost, task cancelled
            result, why = None, f"lost by Ray: {type(e).__name__}: {str(e).splitlines()[0][:300]}"
        if why is None:
            _write_shard(out, t, result)
            log(f"[hpsg-ray] {t.shard.name} done on {result['host']} (try {t.number}, {result['wall_s']:.0f} s)")
            continue
        t.failures.append(why)
        log(f"[hpsg-ray] {t.shard.name} try {t.number} failed: {why}")
        if result is not None and result["rc"] == USAGE_ERROR:
            given_up.append(t)  # hpsg refused its arguments: another try would too
        elif t.number < max_tries:
            retries += 1
            submit(Try(t.shard, t.number + 1, t.failures))
        else:
            given_up.append(t)
    if given_up:
        raise ShardFailed(
            "; ".join(f"{t.shard.name} failed {len(t.failures)} tries: {t.failures[-1]}" for t in given_up)
            + f" (finished shards are kept in {out / 'shards'}; run the same command again to retry the rest)"
        )
    return {"shards": len(shards), "reused": reused, "retries": retries}


def merge(hpsg: str, out: Path, shards: list[Shard]) -> str:
    """``hpsg report merge`` of the shards into ``out``; returns its summary line."""
    dirs = [str(out / "shards" / s.name) for s in shards]
    proc = subprocess.run([hpsg, "report", "merge", "--out", str(out), *dirs], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"hpsg report merge failed: {proc.stderr.strip()}")
    return proc.stdout.strip()


def connect(address: str) -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(address=address, logging_level="WARNING", log_to_driver=False, ignore_reinit_error=True)


def eprint(*a) -> None:
    print(*a, file=sys.stderr, flush=True)
