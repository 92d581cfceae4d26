"""One description of the swarm's services for the launcher and for docker/compose.yaml."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.maths import geodesy, shapes
from groundstation.swarmspec import (HOME_SPACING_M, Addressing, demo_compose, home_positions,
                                     swarm_services)

HOMES3 = home_positions((47.397742, 8.545594, 488.0), [0.0, 2.0, -2.0])

REPO = Path(__file__).resolve().parents[2]
ORIGIN = (47.397742, 8.545594, 488.0)


def test_compose_file_is_what_swarmspec_renders():
    committed = (REPO / "docker" / "compose.yaml").read_text()
    assert committed == demo_compose(), (
        "docker/compose.yaml is out of date: python -m groundstation.swarmspec > docker/compose.yaml")


def test_native_services_pair_each_agent_with_its_vehicle():
    ports = (15001, 15011, 15021)
    net = Addressing.native(ports, 17447)
    services = swarm_services(3, net, homes=HOMES3, swarm="t1", speedup="4")
    by_name = {s.name: s for s in services}
    assert list(by_name) == ["router", "vehicle-1", "vehicle-2", "vehicle-3",
                             "agent-1", "agent-2", "agent-3"]
    assert "tcp/127.0.0.1:17447" in by_name["router"].argv
    for uav_id, port in zip((1, 2, 3), ports):
        vehicle, agent = by_name[f"vehicle-{uav_id}"].argv, by_name[f"agent-{uav_id}"].argv
        assert vehicle[vehicle.index("--listen") + 1] == f"udpin://127.0.0.1:{port}"
        assert vehicle[vehicle.index("--sysid") + 1] == str(uav_id)
        assert agent[agent.index("--vehicle") + 1] == f"udpout://127.0.0.1:{port}"
        assert agent[agent.index("--zenoh") + 1] == "tcp/127.0.0.1:17447"
        # every process of a run uses the same speedup
        assert vehicle[vehicle.index("--speedup") + 1] == agent[agent.index("--speedup") + 1] == "4"


def test_co_hosted_agents_take_their_uavs_vehicles_in_id_order():
    ports = tuple(range(16000, 16070, 10))
    net = Addressing.native(ports, 17448)
    homes = home_positions(ORIGIN, np.arange(7.0))
    services = swarm_services(7, net, homes=homes, swarm="t2", vehicle_processes="one",
                              agents_per_process=3)
    agents = {s.name: s for s in services if s.role == "agent"}
    assert list(agents) == ["agents-1-3", "agents-4-6", "agent-7"]  # ceil(7 / 3) processes
    for name, ids in (("agents-1-3", (1, 2, 3)), ("agents-4-6", (4, 5, 6))):
        argv = agents[name].argv
        assert argv[:3] == ("swarm-agent", "--ids", f"{ids[0]}-{ids[-1]}")
        assert [b for a, b in zip(argv, argv[1:]) if a == "--vehicle"] == [
            f"udpout://127.0.0.1:{ports[i - 1]}" for i in ids]
        assert argv[argv.index("--zenoh") + 1] == "tcp/127.0.0.1:17448"
        # ready lines come in id order: the last UAV's means all of them are up
        assert agents[name].ready_pattern == f"^swarm-agent {ids[-1]} ready on swarm "
        assert agents[name].depends_on == ("router", "vehicles")
    assert agents["agent-7"].argv[:5] == ("swarm-agent", "--id", "7", "--vehicle", f"udpout://127.0.0.1:{ports[6]}")


@pytest.mark.parametrize("per_process", [1, 2])
def test_all_states_reaches_every_agent_process_and_only_with_it(per_process):
    net = Addressing.native((1, 2, 3), 9)
    for all_states in (False, True):
        agents = [s for s in swarm_services(3, net, homes=HOMES3, agents_per_process=per_process,
                                            all_states=all_states) if s.role == "agent"]
        assert agents and all(("--all-states" in s.argv) == all_states for s in agents)


@pytest.mark.parametrize("per_process, reason", [(0, "1..3"), (4, "1..3")])
def test_agents_per_process_out_of_range_is_refused(per_process, reason):
    from groundstation.errors import GroundStationError

    with pytest.raises(GroundStationError, match=reason):
        swarm_services(3, Addressing.native((1, 2, 3), 9), homes=HOMES3, agents_per_process=per_process)


def test_compose_and_native_differ_only_in_addresses():
    homes = home_positions(ORIGIN, np.arange(11.0))
    native = swarm_services(11, Addressing.native(tuple(range(20000, 20011)), 20100),
                            homes=homes, speedup="S")
    compose = swarm_services(11, Addressing.compose(11), homes=homes, speedup="S")
    assert [s.name for s in native] == [s.name for s in compose]
    for a, b in zip(native, compose):
        differing = [(x, y) for x, y in zip(a.argv, b.argv) if x != y]
        assert len(a.argv) == len(b.argv)
        # only endpoints/URLs differ: compose reaches services by name on default ports
        assert all("://" in x or x.startswith("tcp/") for x, _ in differing), differing


def test_compose_file_structure():
    yaml = pytest.importorskip("yaml", reason="PyYAML is not installed")
    doc = yaml.safe_load((REPO / "docker" / "compose.yaml").read_text())
    services = doc["services"]
    vehicles = [n for n in services if n.startswith("vehicle-")]
    agents = [n for n in services if n.startswith("agent-")]
    assert len(vehicles) == len(agents) == 11 and "router" in services
    for i in range(1, 12):
        cmd = services[f"agent-{i}"]["command"]
        assert cmd[cmd.index("--vehicle") + 1] == f"udpout://vehicle-{i}:14560"
        assert services[f"agent-{i}"]["depends_on"][f"vehicle-{i}"]["condition"] == "service_healthy"
    for name, svc in services.items():
        assert svc["image"] == "swarm-stack:latest" and "build" not in svc  # docker/build.sh builds
        # only the router and the vehicles are reachable from the host, on its loopback only
        if name == "router" or name.startswith("vehicle-"):
            assert svc["networks"] == ["swarm", "host-access"]
            assert len(svc["ports"]) == 1 and svc["ports"][0].startswith("127.0.0.1:")
        else:
            assert svc["networks"] == ["swarm"] and "ports" not in svc
        if name != "groundstation":
            assert svc["restart"] == "unless-stopped" and svc["healthcheck"]["test"][0] == "CMD"
    gs = services["groundstation"]["command"]
    assert gs[:3] == ["groundstation", "up", "--attach"] and "demo" in gs and "--json" in gs
    # the path of any running swarm: found on the bus, its size from presence
    assert gs[gs.index("--zenoh") + 1] == "tcp/router:7447" and "--vehicles" not in gs
    recorded = gs[gs.index("--record-vehicles") + 1].split(",")
    assert recorded == [f"udpout://vehicle-{i}:14560" for i in range(1, 12)]
    assert doc["networks"]["swarm"]["internal"] is True
    assert doc["networks"]["host-access"]["driver_opts"] == {
        "com.docker.network.bridge.enable_ip_masquerade": "false"}


def test_homes_line_up_in_the_order_of_the_formation_slots():
    lateral = shapes.make_shape("v", 11, 4.0)[:, 1]  # east offsets: 0, 2, -2, 4, -4, ...
    homes = np.array(home_positions(ORIGIN, lateral))
    ned = geodesy.global_to_ned(homes[:, 0], homes[:, 1], homes[:, 2], ORIGIN)
    d = np.linalg.norm(ned[:, None, :2] - ned[None, :, :2], axis=2) + np.eye(11) * 1e9
    assert d.min() == pytest.approx(HOME_SPACING_M, abs=0.02)
    assert np.all(ned[:, 0] < 0)  # south of the origin, clear of the V that forms about it
    # west to east in the same order as the slots: no two paths to the V cross
    assert list(np.argsort(ned[:, 1])) == list(np.argsort(lateral))


def test_vehicle_command_lines_parse_in_the_southern_hemisphere():
    # "--home -35.3,..." would be read as an option: the value must ride on "--home=".
    from simvehicle.cli import build_parser

    homes = [(-35.363261, 149.165230 + 1e-4 * i, 584.0) for i in range(2)]
    services = swarm_services(2, Addressing.native((14560, 14570), 7447), homes=homes)
    vehicles = [s for s in services if s.role == "vehicle"]
    assert len(vehicles) == 2
    for service, home in zip(vehicles, homes):
        args = build_parser().parse_args(list(service.argv[1:]))
        assert args.home is not None and str(home[0]) in str(args.home)


def test_one_vehicle_process_runs_each_vehicle_where_its_own_process_would(tmp_path):
    # the one process's command line gives every vehicle the sysid, port, home and signing
    # key the per-UAV processes give it; the agents are unchanged
    from groundstation.keys import SecretsLayout
    from simvehicle.cli import build_parser, configs_from_args

    secrets = SecretsLayout(tmp_path)
    (tmp_path / "mavlink").mkdir()
    for uav_id in (1, 2, 3):
        secrets.signing_key(uav_id).write_text(bytes([uav_id] * 32).hex())
    net = Addressing.native((15001, 15011, 15041), 17447)
    per_uav = swarm_services(3, net, homes=HOMES3, secrets=secrets, vehicle_processes="per-uav")
    one = swarm_services(3, net, homes=HOMES3, secrets=secrets, vehicle_processes="one")
    assert [s.name for s in one] == ["router", "vehicles", "agent-1", "agent-2", "agent-3"]
    assert [s.argv for s in one if s.role == "agent"] == [s.argv for s in per_uav if s.role == "agent"]
    assert all(s.depends_on == ("router", "vehicles") for s in one if s.role == "agent")

    def configs(service):
        return configs_from_args(build_parser().parse_args(list(service.argv[1:])))

    alone = [cfg for s in per_uav if s.role == "vehicle" for cfg in configs(s)]
    (vehicles,) = [s for s in one if s.role == "vehicle"]
    together = configs(vehicles)
    assert [(c.sysid, c.listen, c.signing_key) for c in together] == \
        [(c.sysid, c.listen, c.signing_key) for c in alone]
    # homes as given (a process of its own puts its first vehicle a zero offset away: 1e-14 deg)
    assert [c.home for c in together] == HOMES3
    assert np.allclose([c.home for c in together], [c.home for c in alone], rtol=0, atol=1e-9)
    assert len({c.signing_key for c in together}) == 3
    assert set(vehicles.secrets) == {secrets.signing_key(i) for i in (1, 2, 3)}


def test_unknown_vehicle_processes_is_a_clear_error():
    from groundstation.errors import GroundStationError

    with pytest.raises(GroundStationError, match="per-uav"):
        swarm_services(2, Addressing.native((14560, 14570), 7447), homes=HOMES3[:2],
                       vehicle_processes="some")


@pytest.mark.parametrize("args, reason", [
    (["--agents-per-process", "0"], "--agents-per-process must be 1..254, got 0"),
    (["--agents-per-process", "3", "--secure"], "--agents-per-process goes with a swarm up starts"),
])
def test_up_refuses_agents_per_process_it_cannot_run(tmp_path, args, reason):
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "groundstation.cli", "up", "--vehicles", "3",
                           "--runs-dir", str(tmp_path / "runs"), *args],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and reason in done.stderr, done.stderr
    assert not (tmp_path / "runs").exists()  # refused before anything started
