"""Helpers for tests that check processes they started are gone (by PID, never by name)."""

from __future__ import annotations

import os
import signal
import socket
import time
from pathlib import Path


def pid_gone(pid: int) -> bool:
    """True once the process no longer runs (absent, or a zombie nobody has reaped yet)."""
    fields = _stat_fields(pid)
    return fields is None or fields[0] in ("Z", "X")


def wait_until(predicate, timeout_s: float, interval_s: float = 0.05) -> bool:
    """Poll a condition until it holds or the timeout passes; return whether it held."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval_s)


def tcp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        # connections of a dead listener may sit in TIME_WAIT; only a live listener counts
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _stat_fields(pid: int) -> list[str] | None:
    """/proc/PID/stat's fields after the command name (state first), None if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    # the command name is parenthesised and may contain spaces
    return stat.rsplit(")", 1)[1].split()


def start_time(pid: int) -> int | None:
    """When the process started (clock ticks since boot): with its PID, who it is."""
    fields = _stat_fields(pid)
    return None if fields is None else int(fields[19])


def thread_nice_values(pid: int) -> set[int]:
    """The nice values of the process's threads (Linux keeps one per thread)."""
    found = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text()
        except (FileNotFoundError, ProcessLookupError):  # a thread that just ended
            continue
        found.add(int(stat.rsplit(")", 1)[1].split()[16]))
    return found


def children_of(pid: int) -> dict[int, int]:
    """The running children of ``pid`` (by their parent PID in /proc), with their start times."""
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = _stat_fields(int(entry.name))
            if fields is not None and int(fields[1]) == pid and fields[0] not in ("Z", "X"):
                found[int(entry.name)] = int(fields[19])
    return found


def still_running(known: dict[int, int]) -> list[int]:
    """Those of ``known`` (PID -> start time) that still run: same PID, same start time."""
    return [pid for pid, started in known.items()
            if not pid_gone(pid) and start_time(pid) == started]


def kill_leftovers(known: dict[int, int], timeout_s: float) -> list[int]:
    """Give the processes of ``known`` ``timeout_s`` to end, then SIGKILL (by PID, once sure
    it is the same process) those that did not; the PIDs that needed it."""
    wait_until(lambda: not still_running(known), timeout_s)
    left = still_running(known)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return left
