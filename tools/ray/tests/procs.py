"""Finding processes through /proc, for the test scripts that kill a shard mid-run."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable


def processes(matches: Callable[[list[str]], bool]) -> list[int]:
    """Pids whose command line (argv) `matches`."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if matches([a.decode(errors="replace") for a in argv]):
            found.append(int(entry))
    return found


def has_pair(argv: list[str], flag: str, value: str) -> bool:
    """Whether `flag value` appears in argv."""
    return [flag, value] in [argv[i : i + 2] for i in range(len(argv) - 1)]


def children(pid: int) -> list[int]:
    """Pids whose parent is `pid`."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        # Field 4 (after the parenthesised command name) is the parent pid.
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            found.append(int(entry))
    return found
