"""Process supervision for a local swarm: start, wait until ready, stop everything.

Each child runs in its own session (so a terminal's Ctrl-C reaches only the launcher, which
then stops the children in order), with stdout and stderr into one log file per process in the
run folder. A reader thread per child copies its output to the log and watches for the child's
ready line. ``stop()`` sends SIGTERM to every child's process group, waits a grace period, then
SIGKILLs what is left, so nothing the launcher started outlives it. Children also get
PR_SET_PDEATHSIG (SIGTERM), so even a launcher that dies without cleaning up (SIGKILL, the
OOM killer) leaves no orphans behind. The kernel sends that signal when the *thread* that
forked the child ends, not the process: start children from the main thread (as `up` does)
or from a thread that lives as long as the supervisor.
"""

from __future__ import annotations

import collections
import ctypes
import ctypes.util
import json
import os
import re
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterable, Mapping

from groundstation.errors import GroundStationError

_PR_SET_PDEATHSIG = 1
_LOG_TAIL_LINES = 20


class LaunchError(GroundStationError):
    """A process failed to start, exited early, or did not become ready in time."""


@dataclass(frozen=True)
class ProcessSpec:
    """One process to supervise: its name (also its log's name), argv and ready line."""

    name: str
    argv: tuple[str, ...]
    # Regular expression searched in each output line; None means ready once started.
    ready_pattern: str | None = None
    env: Mapping[str, str] = field(default_factory=dict)
    # added to the child's nice value (0: the launcher's own priority)
    nice: int = 0


def make_run_dir(root: Path, label: str) -> Path:
    """Create and return a new, uniquely named run folder ``root/<UTC time>-<label>``."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    root.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        candidate = root / (f"{stamp}-{label}" if n == 1 else f"{stamp}-{label}-{n}")
        try:
            candidate.mkdir()
        except FileExistsError:
            continue
        return candidate
    raise LaunchError(f"cannot make a new run folder in {root}")


def die_with_parent() -> Callable[[], None] | None:
    """A preexec_fn that asks the kernel to SIGTERM the child when its parent dies (the
    thread that starts it: see the module's note); None where there is no libc prctl.

    libc's prctl is looked up here, in the parent, so the child only makes C calls between
    fork and exec. A parent that died before the prctl took effect cannot signal: the child,
    which then has another parent, exits at once.
    """
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        return None
    prctl = ctypes.CDLL(libc_name, use_errno=True).prctl
    parent = os.getpid()

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent:
            os._exit(128 + signal.SIGTERM)

    return preexec


def _niced(increment: int, then: Callable[[], None] | None) -> Callable[[], None] | None:
    """``then`` (a preexec_fn or None), the nice value raised by ``increment`` first: in the
    child before exec, so every thread it starts inherits it (setpriority on its pid from the
    parent would reach only the thread of that id)."""
    if increment == 0:
        return then

    def preexec() -> None:
        os.nice(increment)
        if then is not None:
            then()

    return preexec


class Child:
    """A started process: its Popen, log file, ready event and last output lines."""

    def __init__(self, spec: ProcessSpec, popen: subprocess.Popen, log_path: Path):
        self.spec = spec
        self.popen = popen
        self.log_path = log_path
        self.ready = threading.Event()
        self.started_at_s = time.monotonic()
        self._pattern = re.compile(spec.ready_pattern) if spec.ready_pattern else None
        if self._pattern is None:
            self.ready.set()
        self._tail: collections.deque[str] = collections.deque(maxlen=_LOG_TAIL_LINES)
        self._reader = threading.Thread(target=self._read_output, name=f"log-{spec.name}",
                                        daemon=True)
        self._reader.start()

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self) -> str:
        """The child's last output lines, for error messages."""
        return "".join(self._tail)

    def _read_output(self) -> None:
        assert self.popen.stdout is not None
        with open(self.log_path, "ab", buffering=0) as log:
            for raw in self.popen.stdout:
                log.write(raw)
                line = raw.decode("utf-8", errors="replace")
                self._tail.append(line)
                if self._pattern is not None and not self.ready.is_set() \
                        and self._pattern.search(line):
                    self.ready.set()

    def join_reader(self, timeout_s: float) -> None:
        self._reader.join(timeout_s)


class Supervisor:
    """Starts processes with per-process logs in ``run_dir/logs`` and stops them all.

    Use as a context manager: leaving the block (normally, by exception or by Ctrl-C) stops
    every process this supervisor started. ``checkpoint`` is called about every 0.1 s while
    it waits for ready lines and may raise to end the wait (e.g. on a stop signal).
    """

    def __init__(self, run_dir: Path, grace_s: float = 3.0,
                 checkpoint: Callable[[], None] | None = None):
        self.run_dir = Path(run_dir)
        self.log_dir = self.run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.grace_s = grace_s
        self.children: list[Child] = []
        self._checkpoint = checkpoint
        self._preexec = die_with_parent()

    def __enter__(self) -> "Supervisor":
        return self

    def __exit__(self, *exc_info) -> None:
        self.stop()

    def start(self, spec: ProcessSpec) -> Child:
        """Start one process; its output goes to ``logs/<name>.log``."""
        if any(c.name == spec.name for c in self.children):
            raise LaunchError(f"a process named {spec.name!r} was already started")
        log_path = self.log_dir / f"{spec.name}.log"
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"  # ready lines must reach the pipe when printed
        env.update(spec.env)
        try:
            popen = subprocess.Popen(
                list(spec.argv), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, env=env, start_new_session=True,
                preexec_fn=_niced(spec.nice, self._preexec))
        except OSError as exc:
            raise LaunchError(f"cannot start {spec.name} ({spec.argv[0]}): {exc}") from exc
        child = Child(spec, popen, log_path)
        self.children.append(child)
        self._write_manifest()
        return child

    def start_all(self, specs: Iterable[ProcessSpec], ready_timeout_s: float) -> list[Child]:
        """Start several processes, then wait until all of them are ready."""
        started = [self.start(spec) for spec in specs]
        self.wait_ready(started, ready_timeout_s)
        return started

    def wait_ready(self, children: Iterable[Child], timeout_s: float) -> None:
        """Wait for each child's ready line; raise LaunchError naming the first that fails."""
        deadline = time.monotonic() + timeout_s
        for child in children:
            while not child.ready.wait(min(0.1, max(0.0, deadline - time.monotonic()))):
                if self._checkpoint is not None:
                    self._checkpoint()
                if not child.alive():
                    child.join_reader(1.0)  # its last lines may still be in the pipe
                    if child.ready.is_set():
                        break
                    raise LaunchError(
                        f"{child.name} exited with code {child.popen.returncode} before it was "
                        f"ready; log {child.log_path}:\n{child.tail()}")
                if time.monotonic() >= deadline:
                    raise LaunchError(
                        f"{child.name} not ready after {timeout_s:.0f} s "
                        f"(waiting for {child.spec.ready_pattern!r}); log {child.log_path}:\n"
                        f"{child.tail()}")

    def exited(self) -> list[Child]:
        """Children that have exited (for a caller that watches for crashes)."""
        return [c for c in self.children if not c.alive()]

    def stop_child(self, child: Child) -> int:
        """Stop one child (SIGTERM, then SIGKILL after the grace period); return its code."""
        self._terminate([child])
        return child.popen.returncode

    def restart(self, child: Child) -> Child:
        """Stop a child if it runs and start it again with the same spec and log."""
        self.stop_child(child)
        self.children.remove(child)
        return self.start(child.spec)

    def stop(self) -> dict[str, int]:
        """Stop every child: SIGTERM to all, wait up to the grace period, SIGKILL the rest.

        Returns each child's exit code (negative: killed by that signal).
        """
        self._terminate(self.children)
        self._write_manifest()
        return {c.name: c.popen.returncode for c in self.children}

    def _terminate(self, children: list[Child]) -> None:
        for child in children:
            if child.alive():
                self._signal_group(child, signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        for child in children:
            try:
                child.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._signal_group(child, signal.SIGKILL)
        for child in children:
            child.popen.wait()
            self._signal_group(child, signal.SIGKILL)  # grandchildren left in its group
            child.join_reader(1.0)

    @staticmethod
    def _signal_group(child: Child, sig: signal.Signals) -> None:
        try:
            os.killpg(child.pid, sig)  # start_new_session made the child its group's leader
        except (ProcessLookupError, PermissionError):
            pass

    def _write_manifest(self) -> None:
        """``processes.json``: what was started, so an operator (or a test) can check it."""
        rows = [{"name": c.name, "pid": c.pid, "argv": list(c.spec.argv),
                 "log": str(c.log_path.relative_to(self.run_dir)),
                 "returncode": c.popen.returncode} for c in self.children]
        tmp = self.run_dir / "processes.json.tmp"
        tmp.write_text(json.dumps(rows, indent=1))
        tmp.replace(self.run_dir / "processes.json")
