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
