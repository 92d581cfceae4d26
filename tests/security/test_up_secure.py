"""`groundstation up --secure` end to end, and the ground station's settings keeper.

The e2e test runs the real thing: `up --secure --free-ports` makes the secrets in its run
folder and starts the router, three signed simvehicles and three agents on the secured bus.
The ground-station commands fly it with the credentials `up` points at; a rogue without
credentials cannot connect; agent 2 is SIGKILLed mid-flight, `up` restarts it, and its very
first state already runs every current setting, though on the secure bus no agent may answer
its settings query: only `up`'s keeper can have handed them over. The V is flown on, agent 2
back in its slot.

SIGNING_LAG: simvehicle stamps its signed frames from a timestamp set once at start and then
advanced by 10 us a frame, so it falls behind the wall clock by about a second a second;
pymavlink refuses a *new* stream more than a minute older than its own clock ("bad new
stream"), so an agent that (re)starts more than about a minute after its vehicle cannot
bring the link up. ArduPilot keeps its signing timestamp at least at real time. Until
simvehicle does, the agent here is restarted early in the flight (hovering after takeoff).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from agent.bus.payloads import FlightSetting, FormationSetting, GainsSetting
from agent.bus.session import BusError, SwarmBus
from agent.maths import shapes
from groundstation.keys import Endpoint, SwarmSecretsSpec, init_secrets
from groundstation.settings_keeper import SettingsKeeper
from tests.launcher.proctools import wait_until
from tests.launcher.test_up_e2e import Up
from tests.security.conftest import SWARM, free_port
from tests.security.test_secure_flight import SwarmView

N = 3  # SwarmView expects UAVs 1..3
SPEEDUP = "3"
ALT_M = 10.0
SPACING_M = 6.0
KILLED = 2


def _gs_command(gs_config: Path, *args: str) -> str:
    done = subprocess.run([sys.executable, "-m", "groundstation.cli", *args, "--zenoh", str(gs_config)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"groundstation {' '.join(args)}: {done.stderr[-2000:]}"
    return done.stdout


def _without_credentials(gs_config: Path) -> zenoh.Config:
    """The ground station's config with its password and client certificate taken out: the
    right CA and endpoint, nothing that proves who it is."""
    text = "".join(line for line in gs_config.read_text().splitlines(keepends=True)
                   if not line.lstrip().startswith("//"))
    conf = json.loads(text)
    del conf["transport"]["auth"]
    tls = conf["transport"]["link"]["tls"]
    conf["transport"]["link"]["tls"] = {"root_ca_certificate": tls["root_ca_certificate"]}
    return zenoh.Config.from_json5(json.dumps(conf))


def _pid(up: Up, name: str) -> int | None:
    try:
        rows = up.processes()
    except (OSError, ValueError):  # being rewritten
        return None
    return next((r["pid"] for r in rows if r["name"] == name and r["returncode"] is None), None)


@pytest.mark.e2e
@pytest.mark.timeout(300)
def test_up_secure_flies_and_a_restarted_agent_gets_the_settings_at_once(tmp_path):
    up = Up(tmp_path, "--secure", "--vehicles", str(N), "--speedup", SPEEDUP)
    try:
        assert up.wait_line("swarm up", 240), up.stderr()
        run_dir = up.run_dir.resolve()
        gs_config = run_dir / "secrets" / "groundstation" / "zenoh.json5"
        assert any(f"--zenoh {gs_config}" in line for line in up.lines), up.stderr()
        manifest = json.loads((run_dir / "secrets" / "swarm.json").read_text())
        port = int(manifest["router_listen"].rsplit(":", 1)[1])
        argv = {p["name"]: p["argv"] for p in up.processes()}
        assert "--config" in argv["router"] and "--signing-key" in argv["vehicles"]

        # no credentials: neither plain TCP nor TLS with only the CA gets a session
        with pytest.raises(BusError):
            SwarmBus(f"tcp/127.0.0.1:{port}").open()
        with pytest.raises(BusError):
            SwarmBus(_without_credentials(gs_config)).open()

        with SwarmBus(str(gs_config)) as gs:
            view = SwarmView(gs)
            # Settings `up` itself never published, from another ground-station session: the
            # keeper can only know them by having heard them. (Kept quick: see SIGNING_LAG.)
            wide = FormationSetting(offsets_ned_m=shapes.make_shape("v", N, SPACING_M),
                                    shape="v", spacing_m=SPACING_M)
            gs.publish(wide)
            view.wait_running(wide)
            takeoff = FlightSetting(action="takeoff", alt_m=ALT_M)
            gs.publish(takeoff)
            view.wait_for(lambda st: len(st) == N and all(
                s.mode == "hold" and abs(s.pos_ned_m[2] + ALT_M) < 0.5 for s in st.values()),
                120, "every UAV hovering at the takeoff altitude")
            current = gs.fetch_settings()  # on the secure bus only the keeper can answer
            assert current["formation"] == wide and current["flight"] == takeoff
            expected = {kind: s.revision for kind, s in current.items()}
            assert all(view.latest[i].revisions == expected for i in range(1, N + 1))

            old_pid = _pid(up, f"agent-{KILLED}")
            last_seq = view.latest[KILLED].seq
            os.kill(old_pid, signal.SIGKILL)
            seen_before_kill = len(view.history)
            assert wait_until(lambda: _pid(up, f"agent-{KILLED}") not in (None, old_pid), 60, 0.2), \
                up.stderr()
            restarted_s = time.time()
            # its seq starts again at 0: the first state of the new process
            first = view.wait_for(lambda _st: next(
                (s for s in view.history[seen_before_kill:] if s.id == KILLED and s.seq < last_seq),
                None), 90, f"a state of the restarted agent {KILLED}")
            print(f"\nrestarted agent {KILLED}: first state {first.stamp_s - restarted_s:.2f} s "
                  f"after its restart (process start-up included), seq {first.seq}")
            assert first.revisions == expected

            # the flight goes on, flown by the ground-station commands on their credentials
            _gs_command(gs_config, "start")
            view.wait_formed(np.asarray(wide.offsets_ned_m), "the wide V, restarted agent included")
            _gs_command(gs_config, "formation", "set", "v", "--spacing", "4")
            narrow = gs.fetch_settings()["formation"]
            assert narrow.spacing_m == 4.0
            view.wait_formed(np.asarray(narrow.offsets_ned_m), "the V of `formation set`")
            status = json.loads(_gs_command(gs_config, "status", "--json"))
            assert [u["id"] for u in status["uavs"]] == list(range(1, N + 1))
            assert status["settings"]["formation"]["revision"] == narrow.revision
            assert all(s.mode == "formation" and abs(s.pos_ned_m[2] + ALT_M) < 1.5
                       for s in view.latest.values())
        up.proc.send_signal(signal.SIGTERM)
        assert up.proc.wait(60) == 143
    finally:
        up.close()


def test_keeper_answers_late_joiners_with_the_newest_of_each_kind(layout, router):
    """On the secure router of conftest: another ground-station session publishes (as a
    ground-station command does); an agent that joins later asks and gets them from the
    keeper, the newest revision of each kind, since no agent may answer."""
    with SwarmBus(str(layout.groundstation_config), swarm=SWARM) as keeper_bus, \
            SwarmBus(str(layout.groundstation_config), swarm=SWARM) as command:
        keeper = SettingsKeeper(keeper_bus).start()
        newer = FormationSetting(offsets_ned_m=((0.0, 0.0), (-4.0, -4.0), (-4.0, 4.0)),
                                 shape="v", revision=200)
        older = FormationSetting(offsets_ned_m=((0.0, 0.0), (0.0, 4.0), (0.0, 8.0)),
                                 shape="line", revision=100)
        gains = GainsSetting(k1=0.4, k2=0.39, sigma_s=0.5, revision=150)
        for setting in (newer, older, gains):
            command.publish(setting)
        assert wait_until(lambda: keeper.revisions() == {"formation": 200, "gains": 150}, 10), \
            keeper.revisions()
        with SwarmBus(str(layout.agent_config(1)), swarm=SWARM) as joiner:
            got = joiner.fetch_settings(own_ids=[1])
        assert got == {"formation": newer, "gains": gains}


def _up(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", "up", "--free-ports",
                           "--runs-dir", str(tmp_path / "runs"), *args],
                          capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def given_secrets(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("given") / "secrets"
    init_secrets(root, SwarmSecretsSpec(vehicles=2, swarm="given",
                                        listen=Endpoint("127.0.0.1", free_port())))
    return root


@pytest.mark.e2e
def test_up_runs_on_given_secrets_at_the_port_they_were_made_for(tmp_path, given_secrets):
    done = _up(tmp_path, "--secrets", str(given_secrets), "--swarm", "given", "--vehicles", "2",
               "--duration", "2")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "swarm up: all 2 UAVs reporting" in done.stderr
    assert f"--zenoh {given_secrets.resolve()}/groundstation/zenoh.json5" in done.stderr
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert not (run_dir / "secrets").exists()  # none made: the given ones were used
    argv = {p["name"]: p["argv"] for p in json.loads((run_dir / "processes.json").read_text())}
    assert argv["router"][-2:] == ["--config", str(given_secrets.resolve() / "router" / "router.json5")]


@pytest.mark.parametrize("args, says", [
    (("--swarm", "other", "--vehicles", "2"), "are for swarm 'given'"),
    (("--swarm", "given", "--vehicles", "3"), "not for 1..3"),
])
def test_up_refuses_secrets_not_made_for_its_swarm(tmp_path, given_secrets, args, says):
    done = _up(tmp_path, "--secrets", str(given_secrets), *args)
    assert done.returncode != 0 and says in done.stderr, done.stderr[-2000:]
    assert not (tmp_path / "runs").exists()  # refused before anything started


def test_up_refuses_secrets_made_for_containers(tmp_path):
    root = tmp_path / "for-compose"
    init_secrets(root, SwarmSecretsSpec(vehicles=1, swarm="default", config_root=Path("/secrets"),
                                        listen=Endpoint("0.0.0.0", 7447),
                                        connect=Endpoint("router", 7447)))
    done = _up(tmp_path, "--secrets", str(root), "--vehicles", "1")
    assert done.returncode != 0 and "/secrets/ca.pem, which is not here" in done.stderr, done.stderr


def test_up_attach_secure_needs_the_secrets(tmp_path):
    done = _up(tmp_path, "--attach", "--secure", "--vehicles", "1")
    assert done.returncode != 0 and "give --secrets DIR" in done.stderr, done.stderr
