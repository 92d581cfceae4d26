"""Starting and stopping the processes a test runs, by their own handles."""

from __future__ import annotations

import signal
import subprocess
import time

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def stop_signals_at_default() -> None:
    """A preexec_fn: SIGINT and SIGTERM at their defaults in the child.

    pytest started by `nohup`, by a script's `cmd &` or by a CI runner has SIGINT ignored, its
    children inherit that, and Python then keeps it ignored (RUNTIME-NOTES): a test that sends
    SIGINT must not depend on how pytest itself was started.
    """
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_DFL)


def popen(args, **kwargs) -> subprocess.Popen:
    """``subprocess.Popen`` for a process a test will send SIGINT or SIGTERM (see
    :func:`stop_signals_at_default`)."""
    return subprocess.Popen(args, preexec_fn=stop_signals_at_default, **kwargs)


def burst(proc: subprocess.Popen, count: int = 3, gap_s: float = 0.01) -> None:
    """``count`` each of SIGINT and SIGTERM in turn, ``gap_s`` apart: a terminal's Ctrl-C to
    the process group, a supervisor's SIGTERM and an impatient operator, all at once."""
    for _ in range(count):
        for sig in STOP_SIGNALS:
            proc.send_signal(sig)  # nothing once it has been waited for
            time.sleep(gap_s)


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
