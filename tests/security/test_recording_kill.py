"""A recording over the secure bus and a signed link, killed mid-write, is readable to its last
complete record.

Real processes: the router from `keys init`'s config, a `simvehicle --signing-key`, and
`groundstation record --signing-key SECRETS --zenoh SECRETS/groundstation/zenoh.json5`, fed
states by agent 1 at about 200 Hz and SIGKILLed while they stream in. Then the same files cut
inside their last record (a power cut; a kill cannot tear a record, each is one write) show the
reader stopping cleanly at the last whole one.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from agent.bus.session import SwarmBus
from groundstation.record import MANIFEST, SWARM_LOG, TLOG_STAMP, tlog_name
from groundstation.recording import load_recording, read_tlog
from tests.security.bus_clients import state
from tests.security.conftest import SWARM
from tests.security.mav_clients import SimVehicleProcess

pytestmark = pytest.mark.timeout(120)


def _tlog_record_ends(path: Path) -> list[int]:
    """Byte offsets where each tlog record ends, from the MAVLink 2 length byte alone."""
    data, ends, at = path.read_bytes(), [], 0
    while at + TLOG_STAMP.size + 2 <= len(data):
        frame = at + TLOG_STAMP.size
        assert data[frame] == 0xFD, f"record at byte {at} is not a MAVLink 2 frame"
        signed = data[frame + 2] & 0x01
        end = frame + 12 + data[frame + 1] + (13 if signed else 0)
        if end > len(data):
            break
        ends.append(end)
        at = end
    return ends


def _wait(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


@pytest.fixture
def killed_recording(layout, router, tmp_path):
    vehicle = SimVehicleProcess("--signing-key", str(layout.signing_key(1)), "--seed", "2")
    out = tmp_path / "rec"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "groundstation.cli", "record", "--out", str(out),
         "--vehicles", f"udpout://127.0.0.1:{vehicle.port}", "--signing-key", str(layout.root),
         "--zenoh", str(layout.groundstation_config), "--swarm", SWARM],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    stop = threading.Event()
    try:
        with SwarmBus(str(layout.agent_config(1)), swarm=SWARM) as agent:
            def publish() -> None:
                seq = 0
                while not stop.wait(0.005):
                    agent.publish(state(1, seq=seq))
                    seq += 1

            feeder = threading.Thread(target=publish)
            feeder.start()
            try:
                def vehicle_recorded() -> bool:
                    manifest = out / MANIFEST
                    return manifest.exists() and bool(json.loads(manifest.read_text())["vehicles"])

                _wait(vehicle_recorded, 60, "the recorder to find the signed vehicle")
                tlog = out / tlog_name(1)
                _wait(lambda: tlog.exists() and len(_tlog_record_ends(tlog)) > 100
                      and _positions_recorded(out) > 10, 60, "vehicle frames, positions among them, in the tlog")
                _wait(lambda: len(_lines(out / SWARM_LOG)) > 200, 60, "states in the swarm log")
                recorder.kill()  # while both files are being written
                recorder.wait(15)
            finally:
                stop.set()
                feeder.join()
        yield out
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
        recorder.stderr.close()
        vehicle.stop()


def _positions_recorded(out: Path) -> int:
    tracks = load_recording(out).tracks
    return len(tracks[1].t_s) if 1 in tracks else 0


def test_a_killed_recording_reads_back_to_its_last_complete_record(killed_recording, tmp_path):
    out = killed_recording
    tlog = out / tlog_name(1)
    ends = _tlog_record_ends(tlog)
    assert ends[-1] == tlog.stat().st_size  # the file ends with a whole record
    frames = list(read_tlog(tlog))
    assert len(frames) == len(ends)
    # The vehicle signs what it sends (MAVLink 2 incompat flag 0x01), the recorder kept it.
    assert all(msg.get_msgbuf()[2] & 0x01 for _, msg in frames)
    rec = load_recording(out)
    assert len(rec.tracks[1].t_s) > 10
    assert rec.swarm.bad_lines == 0
    log = (out / SWARM_LOG).read_text()
    assert log.endswith("\n")
    seqs = [r["payload"]["seq"] for r in map(json.loads, log.splitlines())
            if r.get("payload", {}).get("type") == "state"]
    assert len(seqs) > 200 and seqs == sorted(seqs)
    print(f"\nkilled recording: {len(frames)} tlog records, {len(seqs)} states in the swarm log, "
          "all complete", file=sys.stderr)

    # Cut inside the last record, as a power cut could: the reader stops at the one before.
    for cut in (1, TLOG_STAMP.size, ends[-1] - ends[-2] - 1):
        torn = tmp_path / f"torn-{cut}"
        shutil.copytree(out, torn)
        with open(torn / tlog_name(1), "r+b") as f:
            f.truncate(ends[-2] + cut)
        with open(torn / SWARM_LOG, "r+b") as f:
            f.truncate(len(log.encode()) - 1 - min(cut, 20))
        assert [m.get_msgbuf() for _, m in read_tlog(torn / tlog_name(1))] == \
            [m.get_msgbuf() for _, m in frames[:-1]]
        torn_rec = load_recording(torn)
        assert torn_rec.swarm.bad_lines == 1
        assert len(torn_rec.tracks[1].t_s) >= len(rec.tracks[1].t_s) - 1
