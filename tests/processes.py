"""Stopping a process a test started, by its own handle."""

from __future__ import annotations

import signal
import subprocess


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 20.0, *,
         strict: bool = False) -> int:
    """Send ``sig`` to ``proc`` if it still runs and wait for it; kill it after ``timeout_s``
    (then re-raise TimeoutExpired if ``strict``: the test is about how it stops). Its return code."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        if strict:
            raise
        return proc.returncode


def console_script(name: str) -> str:
    """The installed console script ``name`` of this test run's environment (its bin)."""
    import sys
    from pathlib import Path

    path = Path(sys.executable).parent / name
    if not path.exists():
        raise FileNotFoundError(f"{path}: install the project into this environment (pip install -e '.[test]')")
    return str(path)


class LineReader:
    """A started process's stdout, line by line on a thread, waited on with a timeout."""

    def __init__(self, proc: subprocess.Popen) -> None:
        import queue
        import threading

        self.proc = proc
        self.lines: list[str] = []
        self._queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        try:
            for line in self.proc.stdout:
                self._queue.put(line.rstrip("\n"))
        except (ValueError, OSError):
            pass
        self._queue.put(None)

    def wait_for(self, predicate, timeout_s: float) -> str:
        """The first new line satisfying ``predicate``; AssertionError at EOF or timeout."""
        import queue
        import time

        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self._queue.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                line = ""
            if not line:
                if line is None:
                    self._queue.put(None)  # later waits see the end too
                if line is None or time.monotonic() >= deadline:
                    raise AssertionError(
                        f"no matching line from {self.proc.args[0]} within {timeout_s} s "
                        f"(rc={self.proc.poll()}); it said:\n" + "\n".join(self.lines[-40:]))
            self.lines.append(line)
            if predicate(line):
                return line
