"""The three programs' command lines through their installed entry points: negative
coordinates as typed, the common options before or after the command, and the environment
variables SWARM_ZENOH, SWARM_NAME and SWARM_SIGNING_KEY.

A real Zenoh router, one simvehicle and one swarm-agent (configured from the environment
only) make the swarm the ground-station commands talk to; every process on free loopback
ports, stopped by its handle.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading

import pytest
import zenoh

from agent.bus import zconfig
from groundstation.cli import move_common_options
from tests import processes
from tests.agent.swarm_harness import free_tcp_port
from tests.simvehicle.helpers import MavClient, SimProcess

pytestmark = pytest.mark.timeout(240)

HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL's default home: south and east
HOME_ARG = "-35.363261,149.165230,584"
READY_S = 120.0
COMMAND_S = 90.0
SWARM = "envswarm"


def _env(**variables: str) -> dict[str, str]:
    """This environment without the swarm variables, plus ``variables``."""
    env = {k: v for k, v in os.environ.items() if k not in ("SWARM_ZENOH", "SWARM_NAME", "SWARM_SIGNING_KEY")}
    return {**env, "PYTHONUNBUFFERED": "1", **variables}


def _run(program: str, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([processes.console_script(program), *args], check=False, capture_output=True, text=True,
                          timeout=COMMAND_S, env=env or _env())


# --- the parser and the argv rewrite, as pure functions ------------------------------


def _vector_parser():
    from agent.command_line import ArgumentParser

    p = ArgumentParser(prog="t")
    p.add_argument("--home")
    p.add_argument("-o")
    p.add_argument("--alt", type=float)
    sub = p.add_subparsers(dest="cmd")
    origin = sub.add_parser("set")
    origin.add_argument("where")
    origin.add_argument("--from")
    return p


@pytest.mark.parametrize("argv, expected", [
    (["--home", "-35.36,149.16,584"], {"home": "-35.36,149.16,584"}),
    (["-o", "-1.5e-3,2"], {"o": "-1.5e-3,2"}),
    (["--home=-35.36,149.16,584"], {"home": "-35.36,149.16,584"}),     # the = form as it was
    (["--alt", "-5"], {"alt": -5.0}),                                   # plain argparse takes these
    (["--home", "35.36,149.16,584"], {"home": "35.36,149.16,584"}),
    (["set", "-35.36,149.16,584"], {"cmd": "set", "where": "-35.36,149.16,584"}),  # a positional
    (["set", "x", "--from", "-60,-30,-10"], {"where": "x", "from": "-60,-30,-10"}),  # in a subparser
])
def test_negative_vectors_are_values(argv, expected):
    args = vars(_vector_parser().parse_args(argv))
    assert {k: args[k] for k in expected} == expected


@pytest.mark.parametrize("argv", [["--home", "-1,x"], ["--home", "-x"]])
def test_words_that_are_no_vectors_are_still_options(argv):
    with pytest.raises(SystemExit):
        _vector_parser().parse_args(argv)


@pytest.mark.parametrize("argv, expected", [
    (["--zenoh", "E", "status"], ["status", "--zenoh", "E"]),
    (["--zenoh=E", "--swarm", "s", "formation", "set", "v"], ["formation", "set", "v", "--zenoh=E", "--swarm", "s"]),
    (["-h", "--swarm", "s", "status"], ["-h", "status", "--swarm", "s"]),
    (["status", "--zenoh", "E"], ["status", "--zenoh", "E"]),
    (["--signing-key", "k", "mission", "upload", "f", "--", "x"], ["mission", "upload", "f", "--signing-key", "k", "--", "x"]),
])
def test_common_options_before_the_command_move_behind_it(argv, expected):
    assert move_common_options(argv) == expected


def test_an_option_on_the_line_wins_and_the_variable_is_then_not_even_read(monkeypatch):
    from agent.cli import build_parser

    monkeypatch.setenv("SWARM_ZENOH", "garbage")
    monkeypatch.setenv("SWARM_NAME", "bad name")
    args = build_parser().parse_args(["--id", "1", "--vehicle", "udpout://127.0.0.1:9",
                                      "--zenoh", "tcp/127.0.0.1:7000", "--swarm", "red"])
    assert (args.zenoh, args.swarm, args.signing_key) == ("tcp/127.0.0.1:7000", "red", None)
    monkeypatch.setenv("SWARM_NAME", "  ")  # blank: unset
    monkeypatch.setenv("SWARM_ZENOH", "tcp/127.0.0.1:7001")
    args = build_parser().parse_args(["--id", "1", "--vehicle", "udpout://127.0.0.1:9"])
    assert (args.zenoh, args.swarm) == ("tcp/127.0.0.1:7001", "default")
    assert type(args.zenoh) is str


# --- simvehicle -------------------------------------------------------------------------


def test_simvehicle_takes_a_southern_home_as_typed_and_reports_it():
    with SimProcess("--home", "-35.363261,149.165230,584", console_script=True) as sim, MavClient(sim.port) as c:
        c.hello()
        c.stream_all(5)
        pos = c.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0)
        assert (pos.lat * 1e-7, pos.lon * 1e-7, pos.alt * 1e-3) == pytest.approx(HOME, abs=1e-5)
        home = None
        for _ in range(30):  # HOME_POSITION exists once the GPS has its fix (SIM_GPS_DELAY)
            c.mav.command_long_send(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE(HOME_POSITION)
            try:
                home = c.wait("HOME_POSITION", timeout_s=1.0)
                break
            except AssertionError:
                continue
        assert home is not None, "no HOME_POSITION"
        assert (home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3) == pytest.approx(HOME, abs=1e-5)


def test_simvehicle_signing_key_from_the_environment(tmp_path):
    key = bytes(range(32))
    (tmp_path / "key").write_bytes(key)
    env = _env(SWARM_SIGNING_KEY=str(tmp_path / "key"))
    with SimProcess(console_script=True, env=env) as sim:
        with MavClient(sim.port, signing_key=key) as signed:
            assert signed.hello().get_srcSystem() == 1  # verified against the same key
        with MavClient(sim.port) as unsigned, pytest.raises(AssertionError):
            unsigned.hello(timeout_s=3.0)  # unsigned traffic is refused: the key is in use


@pytest.mark.parametrize("program, args, variable, value", [
    ("simvehicle", [], "SWARM_SIGNING_KEY", "/nonexistent/key"),
    ("swarm-agent", ["--id", "1", "--vehicle", "udpout://127.0.0.1:9"], "SWARM_ZENOH", "not-an-endpoint"),
    ("swarm-agent", ["--id", "1", "--vehicle", "udpout://127.0.0.1:9"], "SWARM_NAME", "no/slash"),
    ("swarm-agent", ["--id", "1", "--vehicle", "udpout://127.0.0.1:9"], "SWARM_SIGNING_KEY", "/nonexistent/key"),
    ("groundstation", ["status"], "SWARM_ZENOH", "tcp/127.0.0.1:99999"),
    ("groundstation", ["status"], "SWARM_NAME", "bad name"),
    ("groundstation", ["mission", "download", "--id", "1", "--count", "1"], "SWARM_SIGNING_KEY", "/nonexistent/key"),
])
def test_a_bad_environment_value_exits_2_naming_the_variable(program, args, variable, value):
    proc = _run(program, *args, env=_env(**{variable: value}))
    assert proc.returncode == 2, proc.stderr
    assert f"{variable}={value!r} in the environment" in proc.stderr, proc.stderr


# --- a hand-built swarm: router, simvehicle, swarm-agent from the environment ---------


@pytest.fixture(scope="module")
def swarm():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs: list[subprocess.Popen] = []

    def start(*argv: str, env: dict[str, str]) -> processes.LineReader:
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        procs.append(proc)
        return processes.LineReader(proc)

    try:
        router = start(processes.console_script("groundstation"), "router", "--listen", endpoint, env=_env())
        router.wait_for(lambda line: line.startswith("router ready on "), READY_S)
        vehicle = start(processes.console_script("simvehicle"), "--listen", "udp://127.0.0.1:0",
                        "--home", HOME_ARG, env=_env())
        url = vehicle.wait_for(lambda line: "simvehicle ready" in line, READY_S).split("url=")[1].split()[0]
        agent = start(processes.console_script("swarm-agent"), "--id", "1", "--vehicle", url,
                      env=_env(SWARM_ZENOH=endpoint, SWARM_NAME=SWARM))
        agent.wait_for(lambda line: f"swarm-agent 1 ready on swarm {SWARM}" in line, READY_S)
        yield endpoint
    finally:
        for proc in reversed(procs):
            processes.stop(proc)


@pytest.mark.parametrize("where", ["before", "after", "environment", "line-over-environment"])
def test_groundstation_status_finds_the_swarm_with_the_common_options_anywhere(swarm, where):
    common = ["--zenoh", swarm, "--swarm", SWARM]
    argv, env = {
        "before": ([*common, "status", "--json"], _env()),
        "after": (["status", "--json", *common], _env()),
        "environment": (["status", "--json"], _env(SWARM_ZENOH=swarm, SWARM_NAME=SWARM)),
        # an unreachable router and a wrong name in the environment, the right ones typed
        "line-over-environment": (["status", "--json", *common],
                                  _env(SWARM_ZENOH=f"tcp/127.0.0.1:{free_tcp_port()}", SWARM_NAME="other")),
    }[where]
    proc = _run("groundstation", *argv, env=env)
    assert proc.returncode == 0, proc.stderr
    snapshot = json.loads(proc.stdout)
    assert snapshot["swarm"] == SWARM and snapshot["members"] == [1]


def test_intruder_inject_takes_negative_vectors_as_typed(swarm):
    tracks: list[dict] = []
    got = threading.Event()

    def on_sample(sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:  # the withdrawal at the end is a DELETE
            tracks.append(json.loads(sample.payload.to_bytes()))
            got.set()

    with zenoh.open(zconfig.client_config(swarm)) as session:
        subscriber = session.declare_subscriber(f"swarm/{SWARM}/intruder/*", on_sample)
        proc = _run("groundstation", "--zenoh", swarm, "intruder", "inject", "--from", "-60,-30,-10",
                    "--velocity", "-4,2,0", "--duration", "0.5", "--swarm", SWARM)
        assert proc.returncode == 0, proc.stderr
        assert got.wait(10.0), "no intruder track on the bus"
        subscriber.undeclare()
    first = tracks[0]
    assert first["pos_ned_m"] == pytest.approx([-60.0, -30.0, -10.0], abs=0.5)
    assert first["vel_ned_mps"] == pytest.approx([-4.0, 2.0, 0.0])
