"""simvehicle as a real process for the vehicle tests: free ports, stopped by its handle."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests import processes

HOME = (-35.363261, 149.165230, 584.0)
_MAIN = "import sys; from simvehicle.cli import main; sys.exit(main())"


class SimVehicleProcess:
    """One ``simvehicle`` process serving one vehicle on ``port`` (udp, 127.0.0.1)."""

    def __init__(self, port: int, *, autopilot: str = "ardupilot", sysid: int = 1, speedup: float = 1.0,
                 signing_key_file: Path | None = None, gcs_port: int | None = None,
                 log_path: Path | None = None) -> None:
        self.port = port
        self.args = [
            sys.executable, "-c", _MAIN,
            "--listen", f"udpin://127.0.0.1:{port}",
            "--sysid", str(sysid),
            "--autopilot", autopilot,
            "--speedup", repr(float(speedup)),
            "--home=" + ",".join(repr(v) for v in HOME),  # "=": the value starts with a minus
            "--seed", "1",
        ]
        if signing_key_file is not None:
            self.args += ["--signing-key", str(signing_key_file)]
        if gcs_port is not None:
            self.args += ["--gcs", f"udpout://127.0.0.1:{gcs_port}"]
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None

    def start(self) -> "SimVehicleProcess":
        out = open(self.log_path, "ab") if self.log_path else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen(self.args, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        finally:
            if self.log_path:
                out.close()
        return self

    def stop(self) -> None:
        if self.proc is None:
            return
        processes.stop(self.proc, timeout_s=5)
        self.proc = None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path and self.log_path.exists() else ""
