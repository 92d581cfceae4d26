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
