"""What one shard runs and how the driver checks what comes back (pure; no Ray).

A `Job` is a command that one Ray task runs with a fresh temporary folder as its working
directory, the files it leaves there that travel back (`outputs`), and a check of those
files once they are on the driver. An evaluation shard is one ``hpsg sim`` writing
``report.json``; a collection shard is one ``hpsg-train collect`` writing ``prefs.sqlite``
and its pictures.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .shards import EpisodeRange, Shard

REPORT = "report.json"
PREFS_DB = "prefs.sqlite"


@dataclass(frozen=True)
class Job:
    """``outputs``: names or glob patterns relative to the working folder; the first is the
    one file a finished shard always has."""

    name: str
    argv: list[str]
    outputs: tuple[str, ...]
    check: Callable[[Path], str | None]


def eval_job(hpsg: str, sim_args: list[str], shard: Shard, pictures: bool = False) -> Job:
    """``hpsg sim`` over the shard's seeds; its report must have exactly those seeds. With
    ``pictures``, the run's pictures (``*.png`` beside its report) come back too."""

    def check(folder: Path) -> str | None:
        path = folder / REPORT
        if not path.is_file():
            return "hpsg sim wrote no report"
        try:
            seeds = [e["seed"] for e in json.loads(path.read_bytes())["episodes"]]
        except (ValueError, KeyError, TypeError) as e:
            return f"unreadable report: {e}"
        want = list(range(shard.first_seed, shard.last_seed + 1))
        return None if seeds == want else f"the report has seeds {seeds}, the shard is {want}"

    argv = [hpsg, "sim", *sim_args, *shard.sim_args(), "--out", "."]
    return Job(shard.name, argv, (REPORT, "*.png") if pictures else (REPORT,), check)


def collect_job(hpsg_train: str, collect_args: list[str], episodes: EpisodeRange) -> Job:
    """``hpsg-train collect`` of the range's episodes; its database must hold states of
    every one of them and of no other."""

    def check(folder: Path) -> str | None:
        path = folder / PREFS_DB
        if not path.is_file():
            return "hpsg-train collect wrote no database"
        try:
            db = sqlite3.connect(path)
            try:
                found = [r[0] for r in db.execute("SELECT DISTINCT episode FROM states ORDER BY episode")]
            finally:
                db.close()
        except sqlite3.Error as e:
            return f"unreadable database: {e}"
        want = list(range(episodes.first, episodes.last + 1))
        return None if found == want else f"the database has states of episodes {found}, the shard is {want}"

    argv = [hpsg_train, "collect", *collect_args, *episodes.collect_args(), "--db", PREFS_DB]
    pictures = PREFS_DB.removesuffix(".sqlite") + ".pictures"
    return Job(episodes.name, argv, (PREFS_DB, PREFS_DB + "-wal", pictures), check)
