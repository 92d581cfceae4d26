"""Real simvehicle processes for the ground station's tests (free ports, stopped by handle)."""

from __future__ import annotations

import contextlib
import os
import re
import queue
import signal
import subprocess
import sys
import threading
import time

from tests import processes

HOME = (47.3977, 8.5456, 488.0)
READY_RE = re.compile(r"simvehicle ready sysid=(\d+) url=(\S+) autopilot=(\w+)")
READY_TIMEOUT_S = 30.0


class SimVehicles:
    """``simvehicle --count N`` on free loopback ports; ``urls`` in sysid order."""

    def __init__(self, count: int, autopilot: str = "ardupilot", sysid: int = 1, speedup: float = 1.0,
                 signing_key_file=None) -> None:
        argv = [sys.executable, "-c", "import sys; from simvehicle.cli import main; sys.exit(main())",
                "--count", str(count), "--listen", "udp://127.0.0.1:0", "--sysid", str(sysid),
                "--autopilot", autopilot, "--home", ",".join(map(str, HOME)), "--speedup", str(speedup)]
        if signing_key_file is not None:
            argv += ["--signing-key", str(signing_key_file)]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self.urls: list[str] = []
        self.sysids: list[int] = []
        # one reader thread for the whole life of the process: it hands the ready lines over
        # and then keeps the pipe drained, so that a chatty vehicle never blocks on it
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, args=(lines,), daemon=True).start()
        deadline = time.monotonic() + READY_TIMEOUT_S
        try:
            while len(self.urls) < count:
                try:
                    line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    raise RuntimeError(f"simvehicle not ready in {READY_TIMEOUT_S} s (rc={self.proc.poll()})") from None
                if line is None:
                    raise RuntimeError(f"simvehicle exited early (rc={self.proc.wait()})")
                m = READY_RE.search(line)
                if m:
                    self.sysids.append(int(m.group(1)))
                    self.urls.append(m.group(2))
        except BaseException:
            self.stop()
            raise

    def _read(self, lines: queue.Queue) -> None:
        with contextlib.suppress(ValueError, OSError):
            for line in self.proc.stdout:
                lines.put(line)
        lines.put(None)

    def pause(self) -> None:
        os.kill(self.proc.pid, signal.SIGSTOP)

    def resume(self) -> None:
        os.kill(self.proc.pid, signal.SIGCONT)

    def stop(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGCONT)
            processes.stop(self.proc, timeout_s=10)

    def __enter__(self) -> "SimVehicles":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
