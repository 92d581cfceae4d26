"""agent.stop_signals: a flag and a wake-up, no lock in the handler. Signals go to child
processes (the handlers a signal installs stay until the process ends: not in pytest's)."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

import pytest

from agent.stop_signals import StopSignals
from tests.bus.conftest import read_line_until, spawn
from tests.processes import burst, stop, stop_signals_at_default

pytestmark = pytest.mark.signals

EXIT_TIMEOUT_S = 60.0

# The main thread spins in Event.set()/clear() (each takes the Event's non-reentrant lock):
# the old handler, `stop.set()`, deadlocked there when a second signal came inside the first.
BUSY_IN_LOCKS = """
    import sys, threading
    from agent.stop_signals import StopSignals
    busy = threading.Event()
    with StopSignals() as signals:
        print("ready", flush=True)
        while not signals.stopping:
            busy.set(); busy.clear()
        print("stopping on", signals.signum, flush=True)
        # a clean-up the rest of the burst must not cut short
        for _ in range(200_000):
            busy.set(); busy.clear()
        print("cleaned up", flush=True)
    sys.exit(signals.exit_code)
"""

WAITING = """
    import sys
    from agent.stop_signals import StopSignals
    with StopSignals() as signals:
        print("ready", flush=True)
        assert signals.wait()
        print("stopping on", signals.signum, flush=True)
    sys.exit(signals.exit_code)
"""

ASYNCIO = """
    import asyncio, sys
    from agent.stop_signals import StopSignals

    async def main(signals):
        stop = asyncio.Event()
        signals.on_stop(asyncio.get_running_loop(), stop.set)
        print("ready", flush=True)
        await stop.wait()
        print("stopping on", signals.signum, flush=True)
        await asyncio.sleep(0.2)  # the rest of the burst arrives while it cleans up
        return 0

    with StopSignals() as signals:
        sys.exit(asyncio.run(main(signals)))
"""


def child(code: str) -> subprocess.Popen:
    return spawn([sys.executable, "-c", textwrap.dedent(code)])


@pytest.mark.parametrize("code", [BUSY_IN_LOCKS, WAITING, ASYNCIO], ids=["busy", "wait", "asyncio"])
def test_a_burst_stops_once_by_the_first_signal(code):
    proc = child(code)
    try:
        read_line_until(proc, lambda line: line == "ready\n", 30)
        burst(proc)
        rc = proc.wait(EXIT_TIMEOUT_S)
        assert read_line_until(proc, lambda line: line.startswith("stopping on"), 1) \
            == f"stopping on {int(signal.SIGINT)}\n"
        assert rc == (0 if code is ASYNCIO else 130), proc.stderr.read()
        assert proc.stderr.read() == ""
    finally:
        stop(proc, signal.SIGKILL)
        proc.stdout.close()
        proc.stderr.close()


def _sigint_ignored() -> None:
    stop_signals_at_default()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # as `nohup` or a script's `cmd &` leave it


def test_a_stop_signal_ignored_at_start_stays_ignored():
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(WAITING)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_ignored)
    try:
        assert proc.stdout.readline() == "ready\n"
        proc.send_signal(signal.SIGINT)  # delivered first: had it counted, it would have stopped it
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(EXIT_TIMEOUT_S) == 143
        assert proc.stdout.readline() == f"stopping on {int(signal.SIGTERM)}\n"
    finally:
        stop(proc, signal.SIGKILL)
        proc.stdout.close()
        proc.stderr.close()


def _wakeup_fd() -> int:
    fd = signal.set_wakeup_fd(-1)
    signal.set_wakeup_fd(fd)
    return fd


def test_without_a_signal_the_handlers_and_wakeup_fd_are_put_back():
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    wakeup_fd = _wakeup_fd()
    with StopSignals() as signals:
        assert _wakeup_fd() != wakeup_fd
        assert signal.getsignal(signal.SIGTERM) not in before.values()
        assert not signals.wait(0.01) and not signals.stopping
        signals.exit_if_stopping()  # no signal: carries on
    assert {sig: signal.getsignal(sig) for sig in before} == before
    assert _wakeup_fd() == wakeup_fd
    with pytest.raises(RuntimeError):
        _ = signals.exit_code
