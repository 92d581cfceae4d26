"""The ``simvehicle`` command line: ready lines, ports, sysids, clean exit, clear errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from simvehicle.cli import build_parser, configs_from_args
from simvehicle.config import BASE_PORT, load_signing_key, parse_home, parse_udp_url
from simvehicle.errors import ConfigError, SimVehicleError
from tests.simvehicle.helpers import MavClient, SimProcess

pytestmark = pytest.mark.timeout(60)


def _configs(*argv: str):
    return configs_from_args(build_parser().parse_args(list(argv)))


def test_defaults_follow_the_architecture_ports_and_sysids():
    (cfg,) = _configs("--instance", "3")
    assert cfg.sysid == 4 and cfg.listen == ("127.0.0.1", BASE_PORT + 30)
    many = _configs("--count", "3", "--sysid", "10", "--listen", "udp://127.0.0.1:15000")
    assert [c.sysid for c in many] == [10, 11, 12]
    assert [c.listen[1] for c in many] == [15000, 15010, 15020]
    assert [c.instance for c in many] == [0, 1, 2]
    # The vehicles of one process stand 5 m apart, east of the first.
    assert many[0].home[1] < many[1].home[1] < many[2].home[1]
    assert many[0].home[0] == pytest.approx(many[2].home[0])


def test_count_takes_each_vehicles_listen_home_and_signing_key(tmp_path):
    for sysid in (4, 5):
        (tmp_path / f"uav-{sysid}.key").write_text(bytes([sysid] * 32).hex())
    two = _configs("--count", "2", "--sysid", "4",
                   "--listen", "udp://127.0.0.1:15000", "--listen", "udp://127.0.0.2:15555",
                   "--home=-35.1,149.1,500", "--home=-35.2,149.2,510",
                   "--signing-key", str(tmp_path / "uav-{sysid}.key"))
    assert [c.listen for c in two] == [("127.0.0.1", 15000), ("127.0.0.2", 15555)]
    assert [c.home for c in two] == [(-35.1, 149.1, 500.0), (-35.2, 149.2, 510.0)]
    assert [c.signing_key for c in two] == [bytes([4] * 32), bytes([5] * 32)]


@pytest.mark.parametrize("argv, reason", [
    (["--count", "3", "--listen", "udp://127.0.0.1:0", "--listen", "udp://127.0.0.1:0"],
     "--listen given 2 times for 3 vehicles"),
    (["--home", "1,2,3", "--home", "1,2,4"], "--home given 2 times for 1 vehicles"),
    (["--signing-key", "/nonexistent/uav-{sysid}.key"], "uav-1.key"),
    (["--count", "0"], "--count"),
    (["--count", "300"], "sysids"),
    (["--sysid", "0"], "sysids"),
    (["--home", "1,2"], "LAT,LON,ALT"),
    (["--home", "91,0,0"], "latitude"),
    (["--listen", "tcp://127.0.0.1:1"], "scheme"),
    (["--listen", "udp://127.0.0.1:x"], "port"),
    (["--gcs", "udpout://127.0.0.1:0"], "needs a port"),
    (["--signing-key", "/nonexistent/key"], "signing-key"),
])
def test_bad_input_is_a_clear_config_error(argv, reason):
    with pytest.raises(ConfigError, match=reason) as info:
        _configs(*argv)
    assert isinstance(info.value, SimVehicleError) and isinstance(info.value, ValueError)


def test_parsers():
    assert parse_udp_url("udpin://127.0.0.1:0", ("udp", "udpin")) == ("127.0.0.1", 0)
    assert parse_home("47.1, 8.5, 400") == (47.1, 8.5, 400.0)


def test_signing_key_file_formats(tmp_path):
    raw = bytes(range(32))
    (tmp_path / "hex").write_text(raw.hex() + "\n")
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "short").write_text("abcd")
    assert load_signing_key(tmp_path / "hex") == raw
    assert load_signing_key(tmp_path / "raw") == raw
    with pytest.raises(ConfigError):
        load_signing_key(tmp_path / "short")


def test_process_prints_one_ready_line_per_vehicle_and_exits_cleanly_on_sigterm():
    with SimProcess("--count", "3", "--sysid", "5", count=3) as sim:
        assert sim.sysids == [5, 6, 7]
        assert len(set(sim.ports)) == 3
        for sysid, port in zip(sim.sysids, sim.ports):
            with MavClient(port) as c:
                assert c.hello().get_srcSystem() == sysid
    assert sim.proc.returncode == 0


def test_bad_command_line_exits_2_with_a_message():
    proc = subprocess.run([sys.executable, "-m", "simvehicle.cli", "--home", "nowhere"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert "simvehicle: error: --home" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_port_in_use_is_reported():
    with SimProcess() as first:
        proc = subprocess.run([sys.executable, "-m", "simvehicle.cli", "--listen",
                               f"udp://127.0.0.1:{first.port}"], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2 and "cannot listen" in proc.stderr


def test_gcs_target_receives_the_stream_without_asking(tmp_path):
    with MavClient(1, heartbeat_s=None) as gcs:  # only its socket is used, to listen
        gcs_port = gcs.sock.getsockname()[1]
        with SimProcess("--gcs", f"udpout://127.0.0.1:{gcs_port}", "--autopilot", "px4"):
            hb = gcs.wait("HEARTBEAT", timeout_s=20)
            assert hb.autopilot == 12
            gcs.wait("GLOBAL_POSITION_INT")
