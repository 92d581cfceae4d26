"""Parameters, MAVLink 2 signing and ADS-B forwarding, with real pymavlink clients."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from simvehicle.flight import FlightController
from tests.simvehicle.helpers import MavClient, SimProcess, port_of, running_server

M = mavlink2
pytestmark = pytest.mark.timeout(120)


def _all_params(c: MavClient, sysid: int) -> dict[str, object]:
    c.mav.param_request_list_send(sysid, 1)
    first = c.wait("PARAM_VALUE")
    got = {first.param_id: first}
    while len(got) < first.param_count:
        m = c.wait("PARAM_VALUE")
        got[m.param_id] = m
    return got


def test_parameter_list_read_and_set_on_ardupilot():
    with running_server("--sysid", "3") as server, MavClient(port_of(server)) as c:
        c.mav.heartbeat_send(M.MAV_TYPE_GCS, 8, 0, 0, 0)
        params = _all_params(c, 3)
        assert params["MAV_SYSID"].param_value == 3, "4.7 names the system id MAV_SYSID"
        assert "SYSID_THISMAV" not in params
        for name in ("WPNAV_SPEED", "WPNAV_ACCEL", "GUID_TIMEOUT", "FS_GCS_ENABLE", "RTL_ALT"):
            assert name in params
        assert sorted(m.param_index for m in params.values()) == list(range(len(params)))
        c.mav.param_request_read_send(3, 1, b"", params["GUID_TIMEOUT"].param_index)
        assert c.wait("PARAM_VALUE").param_id == "GUID_TIMEOUT"
        c.mav.param_set_send(3, 1, b"WPNAV_SPEED", 500.0, M.MAV_PARAM_TYPE_REAL32)
        echo = c.wait("PARAM_VALUE")
        assert (echo.param_id, echo.param_value) == ("WPNAV_SPEED", 500.0)
        assert server.vehicles[0].fleet.max_xy[0] <= 12.5  # applied to the flight limits
        c.mav.param_set_send(3, 1, b"DISARM_DELAY", 7.6, M.MAV_PARAM_TYPE_INT8)
        assert c.wait("PARAM_VALUE").param_value == 8.0, "integer parameters are rounded"
        # The old name is unknown on 4.7 and silently ignored; NaN is refused the same way.
        c.mav.param_set_send(3, 1, b"SYSID_THISMAV", 9.0, M.MAV_PARAM_TYPE_INT16)
        c.mav.param_set_send(3, 1, b"WPNAV_SPEED", math.nan, M.MAV_PARAM_TYPE_REAL32)
        assert c.absent("PARAM_VALUE", 1.0)
        c.mav.param_request_read_send(3, 1, b"WPNAV_SPEED", -1)
        assert c.wait("PARAM_VALUE").param_value == 500.0


def test_guided_timeout_parameter_changes_the_timeout():
    with running_server(speedup=4) as server, MavClient(port_of(server)) as c:
        c.hello()
        c.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 1.0, M.MAV_PARAM_TYPE_REAL32)
        c.wait("PARAM_VALUE")
        flight: FlightController = server.vehicles[0].flight
        assert flight.params.si("setpoint_timeout_s") == 1.0


def _key_file(tmp_path, key: bytes) -> str:
    path = tmp_path / "key"
    path.write_text(key.hex())
    return str(path)


def test_signing_refuses_unsigned_and_wrong_keys_and_signs_its_own(tmp_path):
    key = bytes(range(32))
    with SimProcess("--signing-key", _key_file(tmp_path, key)) as sim:
        with MavClient(sim.port) as plain:
            plain.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            assert plain.absent("COMMAND_ACK", 1.0), "unsigned command was answered"
        with MavClient(sim.port, src_system=250, signing_key=b"\x01" * 32) as wrong:
            wrong.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            assert wrong.absent("COMMAND_ACK", 1.0), "a wrong key was accepted"
        with MavClient(sim.port, src_system=251, signing_key=key) as good:
            hb = good.hello()
            assert hb.get_signed(), "the vehicle must sign what it sends"
            ack = good.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack.result == M.MAV_RESULT_ACCEPTED
        assert sim.alive()


def test_unsigned_vehicle_answers_everyone():
    with running_server() as server, MavClient(port_of(server)) as c:
        hb = c.hello()
        assert not hb.get_signed()


def test_signing_key_file_errors_are_clear(tmp_path):
    bad = tmp_path / "bad"
    bad.write_text("not a key")
    sim = None
    with pytest.raises(RuntimeError, match="signing-key"):
        sim = SimProcess("--signing-key", str(bad), ready_timeout_s=20)
    assert sim is None


def _track(c: MavClient, icao: int, lat: float, lon: float, alt_m: float) -> None:
    c.mav.adsb_vehicle_send(icao, int(lat * 1e7), int(lon * 1e7), M.ADSB_ALTITUDE_TYPE_GEOMETRIC,
                            int(alt_m * 1000), 9000, 500, 0, b"INTRUDR", M.ADSB_EMITTER_TYPE_UAV,
                            0, M.ADSB_FLAGS_VALID_COORDS | M.ADSB_FLAGS_VALID_ALTITUDE, 1200)


def test_adsb_tracks_are_forwarded_to_the_other_clients_and_streamed():
    with running_server() as server, MavClient(port_of(server), 200) as sensor, \
            MavClient(port_of(server), 201) as agent:
        sensor.hello()
        agent.hello()
        _track(sensor, 0xABCDEF, -35.3630, 149.1655, 600.0)
        fwd = agent.wait("ADSB_VEHICLE", timeout_s=2.0)
        assert fwd.get_srcSystem() == 1, "forwarded by the vehicle, as its ADS-B receiver"
        assert fwd.ICAO_address == 0xABCDEF and fwd.lat == int(-35.3630 * 1e7) and fwd.callsign == "INTRUDR"
        # Streamed again while fresh, to every client, with a growing time since last contact.
        again = agent.wait("ADSB_VEHICLE", timeout_s=3.0)
        sensor.wait("ADSB_VEHICLE", timeout_s=3.0)
        assert again.ICAO_address == 0xABCDEF and again.tslc >= fwd.tslc
        assert len(server.vehicles[0].tracks) == 1


def test_adsb_with_no_position_is_dropped():
    with running_server() as server, MavClient(port_of(server), 200) as sensor, \
            MavClient(port_of(server), 201) as agent:
        sensor.hello()
        agent.hello()
        _track(sensor, 1, 95.0, 0.0, 100.0)
        assert agent.absent("ADSB_VEHICLE", 1.5)
        assert len(server.vehicles[0].tracks) == 0
