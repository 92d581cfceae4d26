"""SIGINT and SIGTERM for a program's main thread, handled without a lock.

A Python signal handler runs in the main thread between two bytecodes, possibly while that
thread holds a non-reentrant lock (inside ``threading.Event.set()``, a Condition, logging),
and a second signal runs it again inside the first: a handler that takes a lock can deadlock
its own process (issue 18: a router hung in ``Event.set()`` seven handlers deep). A handler
that raises cuts short whatever clean-up the first signal began. So the handler here only
stores the first signal's number; what wakes the waiting main thread is the interpreter's
wake-up fd (``signal.set_wakeup_fd``), written at the signal in C, with no lock. Signals after
the first are absorbed, and once the program leaves the ``with`` block they are ignored until
it exits, so a burst (a terminal's Ctrl-C to the process group plus a supervisor's SIGTERM)
stops it once, its clean-up whole.

A stop signal that was ignored when the program started (``nohup``, a background job of a
script) stays ignored.

One program, one instance, made and used in the main thread: the blocking waits
(:meth:`StopSignals.wait`) or an asyncio loop of the main thread (:meth:`StopSignals.on_stop`),
never ``loop.add_signal_handler`` beside it (that would take the wake-up fd).
"""

from __future__ import annotations

import asyncio
import os
import select
import signal
import time
from collections.abc import Callable

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """A stop flag set by SIGINT/SIGTERM; a context manager around the program's main work."""

    def __init__(self, signals: tuple[signal.Signals, ...] = STOP_SIGNALS):
        self.signum: int | None = None
        self._signals = signals
        self._previous: dict[int, object] = {}
        self._read_fd = self._write_fd = -1
        self._previous_wakeup_fd = -1

    def __enter__(self) -> StopSignals:
        self._read_fd, self._write_fd = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._previous_wakeup_fd = signal.set_wakeup_fd(self._write_fd, warn_on_full_buffer=False)
        for sig in self._signals:
            if signal.getsignal(sig) is not signal.SIG_IGN:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc_info: object) -> None:
        if self.signum is not None:
            # stopping: later stop signals are ignored until the process ends (the kernel's
            # SIG_IGN, as the interpreter puts SIG_DFL back for Python handlers as it exits)
            for sig in self._previous:
                signal.signal(sig, signal.SIG_IGN)
            return
        for sig, handler in self._previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        signal.set_wakeup_fd(self._previous_wakeup_fd)
        os.close(self._read_fd)
        os.close(self._write_fd)

    def _handle(self, signum: int, _frame: object) -> None:
        # No lock, no raise, no I/O: one attribute store (the wake-up fd has already been written).
        if self.signum is None:
            self.signum = signum

    @property
    def stopping(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int:
        """The shell's code for "ended by that signal" (130 for SIGINT, 143 for SIGTERM)."""
        if self.signum is None:
            raise RuntimeError("no stop signal came")
        return 128 + self.signum

    def exit_if_stopping(self) -> None:
        """Raise SystemExit(exit_code) once a stop signal came: a check point in a long task,
        which unwinds its ``with`` blocks from a known place rather than from a handler."""
        if self.signum is not None:
            raise SystemExit(self.exit_code)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until a stop signal came (True) or ``timeout_s`` passed (False)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while self.signum is None:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return False
            # the handler has run by the time select returns for the signal's byte
            select.select([self._read_fd], [], [], remaining)
            self._drain()
        return True

    def on_stop(self, loop: asyncio.AbstractEventLoop, callback: Callable[[], object]) -> None:
        """Call ``callback`` in ``loop`` (the main thread's) once, when a stop signal comes."""
        def readable() -> None:
            self._drain()
            if self.signum is not None:
                loop.remove_reader(self._read_fd)
                callback()

        if self.signum is not None:
            loop.call_soon(callback)
        else:
            loop.add_reader(self._read_fd, readable)

    def _drain(self) -> None:
        try:
            while os.read(self._read_fd, 512):
                pass
        except BlockingIOError:
            pass
