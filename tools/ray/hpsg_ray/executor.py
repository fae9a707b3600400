"""Shards as Ray tasks: the node check, the retries, the files that come back.

A shard is a `jobs.Job`: a command (``hpsg sim`` for an evaluation, ``hpsg-train collect``
for a collection) that one Ray task runs in a fresh temporary folder on its node. The task
returns the files the job names as one tar archive in memory, so workers need not share a
file system with the driver; the binaries and the model must be at the same path on every
node (see README). Ray itself never retries a task (``max_retries=0``): the driver does, so
that every try is recorded. A try fails when its command exits non-zero (exit 2, arguments
the binary refuses, is not retried), when Ray loses the task (its worker or node died), or
when the job's check of what came back fails (a report lacking some of the shard's seeds,
a database lacking some of its episodes). Only a successful try's files are written, once,
under ``OUT/shards/<name>/`` with its ``shard.json``; a shard folder already there from an
earlier invocation is reused, so an interrupted run resumes.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from .jobs import Job

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
SHARD_LOG = "shard.json"  # controller/src/report/merge.rs: SHARD_LOG_FILE
USAGE_ERROR = 2  # the binaries' exit status for arguments they refuse (clap)


class NodeRefused(RuntimeError):
    """A node whose ``hpsg --version`` differs from the driver's (or that has no hpsg)."""


class ShardFailed(RuntimeError):
    """A shard failed on every try."""


def binary_version(binary: str) -> str:
    """The first line of ``BINARY --version``."""
    out = subprocess.run([binary, "--version"], capture_output=True, text=True, timeout=60)
    if out.returncode != 0:
        raise RuntimeError(f"{binary} --version exited {out.returncode}: {out.stderr.strip()}")
    return out.stdout.strip().splitlines()[0]


def identity(binary: str, versioned: bool) -> dict:
    """What says two copies of a binary are the same build: its ``--version`` (when it has
    one) and the SHA-256 of its file."""
    digest = hashlib.sha256(Path(binary).read_bytes()).hexdigest()
    return {"version": binary_version(binary) if versioned else None, "sha256": digest}


@ray.remote(num_cpus=0, max_retries=0)
def _node_identities(binaries: list[tuple[str, bool]]) -> dict:
    found = {}
    for path, versioned in binaries:
        try:
            found[path] = identity(path, versioned)
        except (OSError, RuntimeError, subprocess.TimeoutExpired) as e:
            found[path] = {"error": str(e)}
    return {"host": socket.gethostname(), "binaries": found}


def _difference(path: str, want: dict, got: dict) -> str | None:
    if "error" in got:
        return f"no usable {path}: {got['error']}"
    if want["version"] is not None and got["version"] != want["version"]:
        return f"{path} --version says {got['version']!r}"
    if got["sha256"] != want["sha256"]:
        return f"{path} is another file (sha256 {got['sha256'][:12]}, the driver's {want['sha256'][:12]})"
    return None


def check_nodes(binaries: list[tuple[str, bool]]) -> tuple[list[dict], dict]:
    """Every alive node's identity of each ``(path, has --version)`` binary; raises
    `NodeRefused` unless all equal the driver's. Returns the nodes and the driver's identities."""
    want = {path: identity(path, versioned) for path, versioned in binaries}
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    refs = [
        _node_identities.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(
            binaries
        )
        for n in nodes
    ]
    found, bad = [], []
    for node, answer in zip(nodes, ray.get(refs, timeout=300)):
        found.append({"node": node["NodeID"], "address": node.get("NodeManagerAddress"), **answer})
        diffs = [d for p, _ in binaries if (d := _difference(p, want[p], answer["binaries"][p]))]
        if diffs:
            bad.append(f"  node {node['NodeID'][:12]} ({node.get('NodeManagerAddress')}): " + "; ".join(diffs))
    if bad:
        first = binaries[0][0]
        said = want[first]["version"] or want[first]["sha256"][:12]
        raise NodeRefused(
            f"refusing the cluster: the driver's {Path(first).name} is {said!r}, and {len(bad)} of {len(found)} nodes differ:\n"
            + "\n".join(bad)
            + "\nput the same build at the same path on every node (see tools/ray/README.md)"
        )
    return found, want


def _describe_exit(rc: int) -> str:
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exited {rc}"


@ray.remote(max_retries=0)
def _run_shard(argv: list[str], outputs: tuple[str, ...]) -> dict:
    node = ray.get_runtime_context().get_node_id()
    tmp = tempfile.mkdtemp(prefix="hpsg-shard-")
    try:
        started = time.monotonic()
        proc = subprocess.run(argv, cwd=tmp, capture_output=True, text=True)
        archive = None
        if proc.returncode == 0:
            buf = io.BytesIO()
            with tarfile.open(fileobj=buf, mode="w") as tar:
                for pattern in outputs:
                    for path in sorted(Path(tmp).glob(pattern)):
                        tar.add(path, arcname=str(path.relative_to(tmp)))
            archive = buf.getvalue()
        return {
            "node": node,
            "host": socket.gethostname(),
            "rc": proc.returncode,
            "archive": archive,
            "wall_s": time.monotonic() - started,
            "stderr_tail": proc.stderr[-1500:],
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@dataclass
class Try:
    job: Job
    number: int
    failures: list[str] = field(default_factory=list)


def _failed_run(job: Job, result: dict) -> str | None:
    """Why a try's command failed, or None when it exited 0."""
    if result["rc"] == 0:
        return None
    lines = [ln for ln in _ANSI.sub("", result["stderr_tail"]).splitlines() if ln.strip()]
    last = next((ln for ln in reversed(lines) if "error" in ln.lower()), lines[-1] if lines else "")
    command = " ".join(Path(job.argv[0]).name.split() + job.argv[1:2])
    return f"{command} {_describe_exit(result['rc'])} on node {result['node'][:12]}; its last words: {last.strip()[:300]}"


def _accept(out: Path, t: Try, result: dict) -> str | None:
    """Unpacks a try's files beside the shard's folder and checks them; renames them into
    place (complete or absent) with ``shard.json`` and returns None, or returns why not."""
    final = out / "shards" / t.job.name
    tmp = out / "shards" / f".{t.job.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(result["archive"]), mode="r") as tar:
        # The "data" filter (no absolute paths, links out, devices) where this Python has it.
        tar.extractall(tmp, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
    why = t.job.check(tmp)
    if why is not None:
        shutil.rmtree(tmp, ignore_errors=True)
        return f"{why} (on node {result['node'][:12]})"
    log = {
        "tries": t.number,
        "node": f"{result['node']} ({result['host']})",
        "failures": t.failures,
        "wall_s": round(result["wall_s"], 3),
    }
    (tmp / SHARD_LOG).write_text(json.dumps(log, indent=2) + "\n")
    os.replace(tmp, final)
    return None


def _done(out: Path, job: Job) -> bool:
    d = out / "shards" / job.name
    return (d / SHARD_LOG).is_file() and all((d / o).exists() for o in job.outputs[:1])


def check_room(cpus_per_shard: float) -> None:
    """Raises `NodeRefused` when no alive node has ``cpus_per_shard`` CPUs: Ray would keep
    the shards pending for ever instead of failing."""
    most = max((n.get("Resources", {}).get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")), default=0.0)
    if most < cpus_per_shard:
        raise NodeRefused(
            f"no node has {cpus_per_shard:g} CPUs for a shard (the most is {most:g}): "
            "pass a smaller --cpus-per-shard, or start the nodes with more (ray start --num-cpus)"
        )


def run_shards(jobs: list[Job], out: Path, cpus_per_shard: float, max_tries: int, log=print) -> dict:
    """Run every job not already in ``out/shards`` until it succeeds or has failed ``max_tries`` times."""
    task = _run_shard.options(num_cpus=cpus_per_shard)
    todo = [j for j in jobs if not _done(out, j)]
    reused = len(jobs) - len(todo)
    if reused:
        log(f"[hpsg-ray] reusing {reused} finished shard(s) in {out / 'shards'}")
    pending: dict = {}

    def submit(t: Try) -> None:
        pending[task.remote(t.job.argv, t.job.outputs)] = t

    for j in todo:
        submit(Try(j, 1))
    retries = 0
    given_up: list[Try] = []
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        t = pending.pop(ready[0])
        try:
            result = ray.get(ready[0])
            why = _failed_run(t.job, result) or _accept(out, t, result)
        except ray.exceptions.RayError as e:  # worker or node lost, task cancelled
            result, why = None, f"lost by Ray: {type(e).__name__}: {str(e).splitlines()[0][:300]}"
        if why is None:
            log(f"[hpsg-ray] {t.job.name} done on {result['host']} (try {t.number}, {result['wall_s']:.0f} s)")
            continue
        t.failures.append(why)
        log(f"[hpsg-ray] {t.job.name} try {t.number} failed: {why}")
        if result is not None and result["rc"] == USAGE_ERROR:
            given_up.append(t)  # the binary refused its arguments: another try would too
        elif t.number < max_tries:
            retries += 1
            submit(Try(t.job, t.number + 1, t.failures))
        else:
            given_up.append(t)
    if given_up:
        raise ShardFailed(
            "; ".join(f"{t.job.name} failed {len(t.failures)} tries: {t.failures[-1]}" for t in given_up)
            + f" (finished shards are kept in {out / 'shards'}; run the same command again to retry the rest)"
        )
    return {"shards": len(jobs), "reused": reused, "retries": retries}


def run_checked(argv: list[str], what: str) -> str:
    """Runs a local step (a merge); its stdout, or RuntimeError with its stderr."""
    proc = subprocess.run(argv, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{what} failed: {proc.stderr.strip()}")
    return proc.stdout.strip()


def connect(address: str) -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(address=address, logging_level="WARNING", log_to_driver=False, ignore_reinit_error=True)


def eprint(*a) -> None:
    print(*a, file=sys.stderr, flush=True)
