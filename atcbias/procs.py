"""Processes of this host as /proc shows them (Linux): children of a process, whether one still runs, its memory.

Used to notice at once that a worker's pool process or a whole worker died (the OOM killer's ``kill -9``)
instead of waiting for its jobs' heartbeats to go stale. Elsewhere than Linux both answer conservatively
(no children known; every process alive), and recovery falls back to the heartbeats.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

PROC = Path("/proc")


def worker_name(pid: int | None = None) -> str:
    """The name a process stamps on the jobs it works on (``jobs.worker``): ``<host>:<pid>``."""
    return f"{socket.gethostname()}:{os.getpid() if pid is None else pid}"


def _stat(pid: int) -> tuple[str, int] | None:
    """``(state, parent pid)`` of ``pid``, or None when it does not exist."""
    try:
        text = (PROC / str(pid) / "stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return fields[0], int(fields[1])


def alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie, dead but not yet reaped, counts as dead)."""
    if not PROC.is_dir():
        return True
    stat = _stat(pid)
    return stat is not None and stat[0] not in ("Z", "X")


def children(pid: int) -> set[int]:
    """Living child processes of ``pid``."""
    if not PROC.is_dir():
        return set()
    out = set()
    for entry in PROC.iterdir():
        if entry.name.isdigit():
            stat = _stat(int(entry.name))
            if stat is not None and stat[1] == pid and stat[0] not in ("Z", "X"):
                out.add(int(entry.name))
    return out


def vm_kib(pid: int, field_name: str) -> int:
    """A memory figure of ``pid``'s ``/proc/<pid>/status`` in KiB: ``VmRSS`` (resident now), ``VmHWM`` (its
    high-water mark); 0 when the process is gone or there is no ``/proc``."""
    try:
        for line in (PROC / str(pid) / "status").read_text().splitlines():
            if line.startswith(field_name + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0
