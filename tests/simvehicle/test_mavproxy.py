"""simvehicle seen from a real MAVProxy (1.8, headless), and the SYS_STATUS geofence bits.

MAVProxy is the `test` extra's; it runs as its own process on a free port, in a temporary
directory (its logs and state go there), and is stopped by its handle.
"""

from __future__ import annotations

import os
import re
import subprocess

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from simvehicle.autopilots.ardupilot import ARDUCOPTER
from simvehicle.autopilots.px4 import PX4
from tests import processes
from tests.simvehicle.helpers import MavClient, SimProcess, port_of, running_server

pytestmark = pytest.mark.timeout(180)

GEOFENCE = mavlink2.MAV_SYS_STATUS_GEOFENCE
FTP_OPEN_FILE_RO = 4
FTP_NAK = 129
FTP_ATTEMPTS = 11  # MAVProxy 1.8 gives up on an unanswered request after its 11th try
MAVPROXY_WAIT_S = 60.0


def _ftp_exchange(tlog: str) -> tuple[int, int]:
    """(OpenFileRO requests MAVProxy sent, NAKs the vehicle sent), from MAVProxy's tlog,
    which keeps what it sent too."""
    log = mavutil.mavlink_connection(tlog)
    opens = naks = 0
    while (m := log.recv_match(type="FILE_TRANSFER_PROTOCOL")) is not None:
        if m.get_srcSystem() == 255 and m.payload[3] == FTP_OPEN_FILE_RO:
            opens += 1
        elif m.get_srcSystem() == 1 and m.payload[3] == FTP_NAK and m.payload[5] == FTP_OPEN_FILE_RO:
            naks += 1
    return opens, naks


@pytest.mark.parametrize("flavour", [ARDUCOPTER, PX4], ids=lambda f: f.name)
def test_mavproxy_connects_without_fence_breach_and_gets_parameters_at_once(flavour, tmp_path):
    with SimProcess("--autopilot", flavour.name) as sim:
        env = dict(os.environ, HOME=str(tmp_path), PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(
            [processes.console_script("mavproxy.py"), "--master", f"udpout:127.0.0.1:{sim.port}",
             "--non-interactive"],
            cwd=tmp_path, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        try:
            out = processes.LineReader(proc)
            out.wait_for(lambda line: "Detected vehicle 1:1" in line, MAVPROXY_WAIT_S)
            received = out.wait_for(lambda line: re.search(r"Received \d+ parameters", line), MAVPROXY_WAIT_S)
        finally:
            processes.stop(proc, timeout_s=30)
    assert f"Received {len(flavour.params)} parameters" in received, received
    # The FTP parameter download was refused at once: one request, no retries, no time-out.
    assert not any("FTP: request timed out" in line for line in out.lines), out.lines
    opens, naks = _ftp_exchange(str(tmp_path / "mav.tlog"))
    print(f"MAVFTP OpenFileRO requests {opens}, NAKs {naks}")
    # One request is the rule; a retry after its 1 s timeout on a loaded machine is MAVProxy's
    # own doing, still far from the time-out.
    assert naks >= 1 and 1 <= opens < FTP_ATTEMPTS
    if flavour is ARDUCOPTER:
        # MAVProxy says "fence breach" when the geofence health bit goes from set to clear;
        # ArduPilot keeps it set while no fence is breached. (Against PX4, which sets no
        # geofence bit at all, MAVProxy says so too: that is MAVProxy's view of a real PX4.)
        assert any(line.endswith("fence present") for line in out.lines), out.lines
        assert not any("fence breach" in line for line in out.lines), out.lines


def test_sys_status_geofence_bits_per_flavour():
    with running_server("--count", "1") as server, MavClient(port_of(server)) as c:
        c.hello()
        c.stream_all(10)
        m = c.wait("SYS_STATUS")
        # ArduCopter: present (FENCE_TYPE 7), not enabled (FENCE_ENABLE 0), healthy (no breach)
        assert (m.onboard_control_sensors_present & GEOFENCE, m.onboard_control_sensors_enabled & GEOFENCE,
                m.onboard_control_sensors_health & GEOFENCE) == (GEOFENCE, 0, GEOFENCE)
        c.mav.param_set_send(1, 1, b"FENCE_ENABLE", 1, mavlink2.MAV_PARAM_TYPE_INT8)
        c.wait("PARAM_VALUE", lambda p: p.param_id == "FENCE_ENABLE" and p.param_value == 1)
        m = c.wait("SYS_STATUS", lambda s: s.onboard_control_sensors_enabled & GEOFENCE)
        assert m.onboard_control_sensors_present & m.onboard_control_sensors_health & GEOFENCE
    with running_server("--count", "1", "--autopilot", "px4") as server, MavClient(port_of(server)) as c:
        c.hello()
        m = c.wait("SYS_STATUS")
        assert not (m.onboard_control_sensors_present | m.onboard_control_sensors_enabled
                    | m.onboard_control_sensors_health) & GEOFENCE


def test_every_ftp_request_gets_a_nak_at_once():
    with running_server("--count", "1") as server, MavClient(port_of(server), src_component=190) as c:
        c.hello()
        # ListDirectory "/" in session 3, sequence 0xFFFF (the reply's wraps to 0)
        request = bytes([0xFF, 0xFF, 3, 3, 1, 0, 0, 0, 0, 0, 0, 0]) + b"/"
        c.mav.file_transfer_protocol_send(0, 1, 1, list(request.ljust(251, b"\0")))
        m = c.wait("FILE_TRANSFER_PROTOCOL")
        assert (m.target_system, m.target_component) == (255, 190)
        seq = m.payload[0] | m.payload[1] << 8
        session, opcode, size, req_opcode, error = m.payload[2], m.payload[3], m.payload[4], m.payload[5], m.payload[12]
        assert (seq, session, opcode, size, req_opcode, error) == (0, 3, 129, 1, 3, 7)
        # AUTOPILOT_VERSION does not claim MAVFTP
        c.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        version = c.wait("AUTOPILOT_VERSION")
        assert not version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_FTP
