"""The tlog layout: what TlogWriter writes, pymavlink's own tools read back, cut or whole."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.record import TlogWriter
from groundstation.recording import read_tlog

T0_S = 1_700_000_000.0


def _frames(n: int) -> list[tuple[float, bytes]]:
    mav = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    out = []
    for k in range(n):
        if k % 5 == 0:
            msg = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3)
        else:
            msg = mavlink2.MAVLink_global_position_int_message(k * 100, -353632610 + k, 1491652300 + 2 * k,
                                                               584000 + k, 10000, 150, -20, 5, 9000)
        out.append((T0_S + 0.1 * k, bytes(msg.pack(mav))))
    return out


def _write(path, frames) -> None:
    writer = TlogWriter(path)
    for t_s, frame in frames:
        writer.write_frame(frame, t_s)
    writer.close()


def test_pymavlink_reads_our_tlog_with_timestamps(tmp_path):
    path = tmp_path / "uav-3.tlog"
    frames = _frames(40)
    _write(path, frames)
    conn = mavutil.mavlink_connection(str(path))
    got = []
    while (msg := conn.recv_match()) is not None:
        got.append((msg._timestamp, msg.get_type(), msg.get_srcSystem()))
    conn.close()
    assert len(got) == 40
    assert [t for t, _, _ in got] == pytest.approx([t for t, _ in frames], abs=1e-6)
    assert {k for _, k, _ in got} == {"HEARTBEAT", "GLOBAL_POSITION_INT"} and {s for _, _, s in got} == {3}
    # our own reader agrees with pymavlink's
    ours = [(t, m.get_type()) for t, m in read_tlog(path)]
    assert ours == [(pytest.approx(t, abs=1e-6), k) for t, k, _ in got]


def test_mavlogdump_reads_our_tlog(tmp_path):
    tool = shutil.which("mavlogdump.py")
    if tool is None:
        pytest.skip("mavlogdump.py is not installed")
    path = tmp_path / "uav-3.tlog"
    _write(path, _frames(12))
    out = subprocess.run([sys.executable, tool, "--types", "GLOBAL_POSITION_INT", str(path)],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    lines = [line for line in out.splitlines() if "GLOBAL_POSITION_INT" in line]
    assert len(lines) == 12 - 3  # frames 0, 5, 10 are heartbeats
    assert "lat : -353632609" in lines[0]


@pytest.mark.parametrize("cut_bytes", [1, 7, 9, 30])
def test_a_cut_tlog_ends_at_its_last_complete_record(tmp_path, cut_bytes):
    """What a SIGKILL in the middle of a write would leave (it cannot, writes are whole)."""
    path = tmp_path / "cut.tlog"
    frames = _frames(10)
    _write(path, frames)
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.truncate(size - cut_bytes)
    got = list(read_tlog(path))
    assert len(got) == 9
    assert [t for t, _ in got] == pytest.approx([t for t, _ in frames[:9]], abs=1e-6)
    conn = mavutil.mavlink_connection(str(path))
    count = 0
    while conn.recv_match() is not None:
        count += 1
    conn.close()
    assert count == 9


def test_signed_and_mavlink1_frames_and_a_type_filter(tmp_path):
    signed = mavlink2.MAVLink(None, srcSystem=5, srcComponent=1)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    from pymavlink.dialects.v10 import ardupilotmega as mavlink1

    v1 = mavlink1.MAVLink(None, srcSystem=6, srcComponent=1)
    frames = []
    for k in range(6):
        pos = mavlink2.MAVLink_global_position_int_message(k, 1, 2, 3, 4, 5, 6, 7, 8)
        frames.append((T0_S + k, bytes(pos.pack(signed))))
        frames.append((T0_S + k + 0.5, bytes(mavlink1.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(v1))))
    path = tmp_path / "mixed.tlog"
    _write(path, frames)
    everything = list(read_tlog(path))
    assert [(m.get_type(), m.get_srcSystem()) for _, m in everything] == [
        ("GLOBAL_POSITION_INT", 5), ("HEARTBEAT", 6)] * 6
    only = list(read_tlog(path, {"GLOBAL_POSITION_INT"}))
    assert [m.time_boot_ms for _, m in only] == list(range(6))
    assert [t for t, _ in only] == pytest.approx([T0_S + k for k in range(6)], abs=1e-6)
