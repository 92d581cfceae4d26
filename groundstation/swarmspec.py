"""The one description of a swarm's services: used by the native launcher and by compose.

A swarm of N is a Zenoh router, N simvehicles, N agents (agent i flies vehicle i; one
process each, or co-hosted K to a process) and the ground station. ``swarm_services`` gives each one's command line; ``Addressing`` says how they
find each other: natively every server binds 127.0.0.1 on its own port, in compose every
server binds 0.0.0.0 on its default port inside its own container and is reached by service
name. ``render_compose`` turns the same list into docker/compose.yaml, and a test checks the
committed file is exactly what it renders, so the two cannot drift apart.

Given the ``secrets`` of `groundstation keys init` (a SecretsLayout, with the paths the
processes see), the same services run on the secured bus: the router from its config, each
agent with its own Zenoh config and signing key, each vehicle signing with its key, the ground
station with its own credentials. docker/compose.secure.yaml is that variant, each container
mounting read-only only the secrets it needs (``Service.secrets``).
"""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.maths import geodesy
from groundstation.errors import GroundStationError
from groundstation.keys import GROUNDSTATION_USER, SecretsLayout, agent_user
from groundstation.launcher import ProcessSpec

VEHICLE_BASE_PORT = 14560
VEHICLE_PORT_STEP = 10
ZENOH_PORT = 7447
# UAVs start in a line south of the origin, this far apart (see home_positions).
HOME_SPACING_M = 5.0
HOME_BEHIND_M = 10.0
DEFAULT_SWARM = "default"
# how the simulated vehicles of a swarm are run (swarm_services)
ONE_PROCESS = "one"
PER_UAV = "per-uav"
VEHICLE_PROCESSES = (ONE_PROCESS, PER_UAV)
VEHICLES_SERVICE = "vehicles"
COMPOSE_IMAGE = "swarm-stack:latest"
COMPOSE_SPEEDUP = "${SWARM_SPEEDUP:-1}"  # compose substitutes it; the same for every service
# docker/compose.secure.yaml: the secrets made in docker/secrets, seen at /secrets
COMPOSE_SECRETS_ROOT = Path("/secrets")
COMPOSE_SECRETS_HOST_DIR = "./secrets"

# ready lines each program prints once it serves (see docs/architecture.md)
ROUTER_READY = r"^router ready on "
VEHICLE_READY = r"^simvehicle ready sysid=\d+ "
AGENT_READY = r"^swarm-agent \d+ ready on swarm "

#: Added to the nice value of the ground station's observers (recorder, web view) on a host
#: they share with the swarm: they have no deadline and catch up between the control steps,
#: which have one (co-hosted agents compute a slot's steps in one burst). bench_stack prints
#: what it changes and that the recorder still logs every state.
OBSERVER_NICE = 10


@dataclass(frozen=True)
class Service:
    """One service of the swarm: a process natively, a container in compose."""

    name: str
    role: str  # router | vehicle | agent | groundstation
    argv: tuple[str, ...]  # program name first (a console script of this distribution)
    ready_pattern: str | None = None
    depends_on: tuple[str, ...] = ()
    healthcheck: tuple[str, ...] | None = None  # argv run inside the service's container
    secrets: tuple[Path, ...] = ()  # files and folders of the secrets it reads
    nice: int = 0  # added to its nice value natively (OBSERVER_NICE)

    def process(self) -> ProcessSpec:
        """The native process: the console script found next to this Python."""
        return ProcessSpec(self.name, (program_path(self.argv[0]), *self.argv[1:]),
                           self.ready_pattern, nice=self.nice)


@dataclass(frozen=True)
class Addressing:
    """Where servers listen and how clients reach them."""

    listen_host: str
    vehicle_ports: tuple[int, ...]
    zenoh_port: int
    by_service_name: bool

    @classmethod
    def native(cls, vehicle_ports: tuple[int, ...], zenoh_port: int) -> "Addressing":
        return cls("127.0.0.1", tuple(vehicle_ports), zenoh_port, False)

    @classmethod
    def compose(cls, n: int) -> "Addressing":
        return cls("0.0.0.0", (VEHICLE_BASE_PORT,) * n, ZENOH_PORT, True)

    @property
    def router_host(self) -> str:
        return "router" if self.by_service_name else self.listen_host

    def vehicle_host(self, uav_id: int) -> str:
        return f"vehicle-{uav_id}" if self.by_service_name else self.listen_host

    def vehicle_listen_url(self, uav_id: int) -> str:
        return f"udpin://{self.listen_host}:{self.vehicle_ports[uav_id - 1]}"

    def vehicle_url(self, uav_id: int) -> str:
        """The URL a client (agent, recorder) connects to vehicle ``uav_id`` with."""
        return f"udpout://{self.vehicle_host(uav_id)}:{self.vehicle_ports[uav_id - 1]}"

    @property
    def router_listen(self) -> str:
        return f"tcp/{self.listen_host}:{self.zenoh_port}"

    @property
    def zenoh_endpoint(self) -> str:
        """What clients pass as ``--zenoh``."""
        return f"tcp/{self.router_host}:{self.zenoh_port}"


def default_vehicle_ports(n: int) -> tuple[int, ...]:
    return tuple(VEHICLE_BASE_PORT + VEHICLE_PORT_STEP * i for i in range(n))


def program_path(name: str) -> str:
    """A console script of this distribution: beside the running Python first (a venv that is
    not activated), else on PATH."""
    beside = Path(sys.executable).parent / name
    if beside.is_file():
        return str(beside)
    found = shutil.which(name)
    if found is None:
        raise GroundStationError(f"cannot find the program {name!r}: is swarm-stack installed "
                                 "(pip install .) in this Python's environment?")
    return found


def home_positions(origin: tuple[float, float, float], lateral_m: Sequence[float],
                   spacing_m: float = HOME_SPACING_M) -> list[tuple[float, float, float]]:
    """(lat, lon, alt) of each UAV's home: a line abreast HOME_BEHIND_M south of the origin,
    ``spacing_m`` apart, the UAVs in the west-to-east order of their formation slots
    (``lateral_m``: each slot's east offset), as a crew would lay them out, so that no two
    paths cross while the shape forms."""
    lateral = np.asarray(lateral_m, dtype=float)
    n = len(lateral)
    rank = np.argsort(np.argsort(lateral, kind="stable"), kind="stable")
    ned = np.stack([np.full(n, -HOME_BEHIND_M), (rank - (n - 1) / 2.0) * spacing_m,
                    np.zeros(n)], axis=1)
    lat, lon, alt = geodesy.ned_to_global(ned, origin)
    # 7 decimals of a degree is 1 cm: short, exact enough, and stable in compose.yaml
    return [(round(float(a), 7), round(float(b), 7), round(float(c), 2))
            for a, b, c in zip(lat, lon, alt)]


def scenario_homes(scenario, n: int) -> list[tuple[float, float, float]]:
    """Homes for ``n`` UAVs flying ``scenario`` (groundstation.scenario.Scenario)."""
    o = scenario.origin
    offsets = np.array(scenario.formation_setting(n).offsets_ned_m)
    return home_positions((o.lat_deg, o.lon_deg, o.alt_m), offsets[:, 1])


def _probe(*args: str) -> tuple[str, ...]:
    return ("python", "-m", "groundstation.probe", *args)


def _signing(secrets: SecretsLayout | None, uav_id: int) -> tuple[str, ...]:
    return () if secrets is None else ("--signing-key", str(secrets.signing_key(uav_id)))


def _home_arg(home: tuple[float, float, float]) -> str:
    return "--home=" + ",".join(repr(c) for c in home)


def _vehicle_service(uav_id: int, net: Addressing, home, speedup: str, seed: int,
                     secrets: SecretsLayout | None) -> Service:
    """Vehicle ``uav_id`` as a simvehicle process of its own."""
    return Service(
        f"vehicle-{uav_id}", "vehicle",
        ("simvehicle", "--instance", str(uav_id - 1), "--sysid", str(uav_id),
         "--listen", net.vehicle_listen_url(uav_id), _home_arg(home), "--speedup", speedup,
         "--seed", str(seed + uav_id), *_signing(secrets, uav_id)),
        VEHICLE_READY,
        # the probe's heartbeat is unsigned, and a signed vehicle rightly ignores it
        healthcheck=None if secrets else _probe(
            "mavlink", f"udpout://127.0.0.1:{net.vehicle_ports[uav_id - 1]}"),
        secrets=() if secrets is None else (secrets.signing_key(uav_id),))


def _vehicles_service(n: int, net: Addressing, homes, speedup: str, seed: int,
                      secrets: SecretsLayout | None) -> Service:
    """Vehicles 1..n in one simvehicle process (``--count``), each still its own MAVLink
    system on its own port, at its own home, signing with its own key. It prints a ready
    line per vehicle once every socket is bound: the last one's means all are ready."""
    listens = [f"--listen={net.vehicle_listen_url(i)}" for i in range(1, n + 1)]
    # simvehicle puts each vehicle's sysid for "{sysid}" (its command line's SYSID_FIELD)
    signing = () if secrets is None else ("--signing-key", str(secrets.signing_key("{sysid}")))
    return Service(
        VEHICLES_SERVICE, "vehicle",
        ("simvehicle", "--count", str(n), "--sysid", "1", *listens, *map(_home_arg, homes),
         "--speedup", speedup, "--seed", str(seed), *signing),
        rf"^simvehicle ready sysid={n} ",
        secrets=() if secrets is None else tuple(secrets.signing_key(i) for i in range(1, n + 1)))


def swarm_services(n: int, net: Addressing, *, homes: Sequence[tuple[float, float, float]],
                   swarm: str = DEFAULT_SWARM, speedup: str = "1", seed: int = 1,
                   secrets: SecretsLayout | None = None,
                   vehicle_processes: str = PER_UAV, agents_per_process: int = 1,
                   all_states: bool = False) -> list[Service]:
    """Router, vehicles 1..n (vehicle i at ``homes[i-1]``) and agents 1..n, each with its
    command line; with ``secrets``, on the secured bus and signed MAVLink links.
    ``vehicle_processes``: ONE_PROCESS runs every vehicle in one simvehicle process (the
    service VEHICLES_SERVICE: ten times cheaper per vehicle than a process each), PER_UAV one
    process per vehicle (``vehicle-<i>``: a test can kill one; compose's containers).
    ``agents_per_process`` K > 1 co-hosts the agents of UAVs 1..K, K+1..2K, ... in one
    ``swarm-agent --ids`` process each (``agents-<first>-<last>``; see _agents_service).
    ``all_states``: the agents take every UAV's states (``swarm-agent --all-states``)."""
    if not 1 <= n <= len(net.vehicle_ports):
        raise GroundStationError(f"{n} vehicles, but ports for {len(net.vehicle_ports)}")
    if not 1 <= agents_per_process <= n:
        raise GroundStationError(f"{agents_per_process} agents per process: give 1..{n} (the swarm's size)")
    if agents_per_process > 1 and secrets is not None:
        raise GroundStationError("co-hosted agents share one Zenoh session, but on the secured bus "
                                 "each agent's identity is its own credentials: give the secured "
                                 "swarm one agent per process")
    if secrets is None:
        router = Service("router", "router",
                         ("groundstation", "router", "--listen", net.router_listen), ROUTER_READY,
                         healthcheck=_probe("tcp", f"127.0.0.1:{net.zenoh_port}"))
    else:
        router = Service("router", "router",
                         ("groundstation", "router", "--config", str(secrets.router_config)),
                         ROUTER_READY, healthcheck=_probe("tcp", f"127.0.0.1:{net.zenoh_port}"),
                         secrets=(secrets.router_dir, secrets.ca_cert))
    services = [router]
    if len(homes) != n:
        raise GroundStationError(f"{n} vehicles, but {len(homes)} home positions")
    if vehicle_processes == ONE_PROCESS:
        services.append(_vehicles_service(n, net, homes, speedup, seed, secrets))
    elif vehicle_processes == PER_UAV:
        services += [_vehicle_service(uav_id, net, home, speedup, seed, secrets)
                     for uav_id, home in zip(range(1, n + 1), homes)]
    else:
        raise GroundStationError(f"vehicle processes {vehicle_processes!r}: use one of "
                                 f"{', '.join(VEHICLE_PROCESSES)}")
    vehicle_of = {uav_id: VEHICLES_SERVICE if vehicle_processes == ONE_PROCESS else f"vehicle-{uav_id}"
                  for uav_id in range(1, n + 1)}
    extra = ("--all-states",) if all_states else ()
    if agents_per_process > 1:
        return services + [
            _agents_service(range(first, min(first + agents_per_process, n + 1)), net, vehicle_of,
                            swarm=swarm, speedup=speedup, extra=extra)
            for first in range(1, n + 1, agents_per_process)]
    for uav_id in range(1, n + 1):
        zenoh = net.zenoh_endpoint if secrets is None else str(secrets.agent_config(uav_id))
        services.append(Service(
            f"agent-{uav_id}", "agent",
            ("swarm-agent", "--id", str(uav_id), "--vehicle", net.vehicle_url(uav_id),
             "--zenoh", zenoh, "--swarm", swarm, "--speedup", speedup,
             *_signing(secrets, uav_id), *extra),
            AGENT_READY,
            depends_on=("router", vehicle_of[uav_id]),
            healthcheck=_probe("presence", "--zenoh", zenoh, "--swarm", swarm,
                               "--id", str(uav_id)),
            secrets=() if secrets is None else (
                secrets.client_dir(agent_user(uav_id)), secrets.ca_cert,
                secrets.signing_key(uav_id))))
    return services


def _agents_service(ids: range, net: Addressing, vehicle_of: dict[int, str], *, swarm: str,
                    speedup: str, extra: tuple[str, ...] = ()) -> Service:
    """The co-hosted agents of UAVs ``ids`` in one process: ``swarm-agent --ids`` with each
    UAV's vehicle URL in id order (free ports need not follow any layout). It prints the
    ready lines in id order, so the last UAV's says all are ready. A process of one UAV is
    named and started as a single agent's."""
    if len(ids) == 1:
        which, name = ("--id", str(ids[0])), f"agent-{ids[0]}"
    else:
        which, name = ("--ids", f"{ids[0]}-{ids[-1]}"), f"agents-{ids[0]}-{ids[-1]}"
    vehicles = tuple(arg for uav_id in ids for arg in ("--vehicle", net.vehicle_url(uav_id)))
    return Service(
        name, "agent",
        ("swarm-agent", *which, *vehicles, "--zenoh", net.zenoh_endpoint, "--swarm", swarm,
         "--speedup", speedup, *extra),
        rf"^swarm-agent {ids[-1]} ready on swarm ",
        depends_on=("router", *dict.fromkeys(vehicle_of[uav_id] for uav_id in ids)),
        healthcheck=_probe("presence", "--zenoh", net.zenoh_endpoint, "--swarm", swarm,
                           "--id", str(ids[-1])))


def groundstation_secrets(secrets: SecretsLayout) -> tuple[Path, ...]:
    """What the ground station's processes read: its credentials and every signing key."""
    return (secrets.client_dir(GROUNDSTATION_USER), secrets.ca_cert,
            secrets.signing_key(1).parent, secrets.manifest)


RECORDER_READY = r"^recording \d+ vehicle"


def recorder_service(vehicle_urls: Sequence[str], zenoh: str, *, out_dir: str, swarm: str,
                     origin: tuple[float, float, float], speedup: str,
                     secrets: SecretsLayout | None = None) -> Service:
    """The ground station's recorder: a .tlog per vehicle (URLs in UAV id order) and the
    swarm log of the bus ``zenoh``."""
    secure = () if secrets is None else ("--signing-key", str(secrets.root))
    return Service(
        "recorder", "recorder",
        ("groundstation", "record", "--out", out_dir, "--vehicles", ",".join(vehicle_urls),
         # "--origin=": a southern or western origin would be read as an option
         "--zenoh", zenoh, "--swarm", swarm, "--origin=" + ",".join(repr(c) for c in origin),
         "--speedup", speedup, *secure),
        RECORDER_READY, nice=OBSERVER_NICE)


WEB_READY = r"^web view on http"


def web_service(zenoh: str, *, swarm: str, listen: str) -> Service:
    """The ground station's web view of the bus ``zenoh`` (groundstation.commands.web)."""
    return Service("web", "web", ("groundstation", "web", "--zenoh", zenoh, "--swarm", swarm,
                                  "--listen", listen), WEB_READY, nice=OBSERVER_NICE)


def groundstation_service(n: int, net: Addressing, *, scenario: str, swarm: str,
                          speedup: str, secrets: SecretsLayout | None = None) -> Service:
    """The ground station's container: ``up --attach`` flies the scenario on the swarm it
    finds on the bus, as on any running swarm, recording the vehicles compose started, and
    prints the JSON summary."""
    # on the secured bus, --secrets gives the ground station's Zenoh config and signing keys
    bus = ("--zenoh", net.zenoh_endpoint) if secrets is None else ("--secrets", str(secrets.root))
    return Service(
        "groundstation", "groundstation",
        ("groundstation", "up", "--attach", *bus, "--scenario", scenario,
         "--json", "--swarm", swarm, "--speedup", speedup, "--runs-dir", "/runs",
         "--record-vehicles", ",".join(net.vehicle_url(i) for i in range(1, n + 1))),
        depends_on=tuple(f"agent-{i}" for i in range(1, n + 1)),
        secrets=() if secrets is None else groundstation_secrets(secrets))


# --- docker/compose.yaml ----------------------------------------------------------------

COMPOSE_HEADER = """\
# GENERATED by `python -m groundstation.swarmspec{flag} > docker/{file}` from
# groundstation/swarmspec.py, the description the native launcher uses too; a test checks
# this file is up to date. Do not edit by hand.
#
{usage}#
# ./build.sh makes the image all services run (OFFLINE=1 ./build.sh where no registry or
# package index can be reached). `up` then flies the demo scenario with {n} UAVs and prints
# the ground station's JSON summary; figures and the recording land in ./runs; the ground
# station then exits and the swarm keeps running until Ctrl-C or `docker compose down`.
# SWARM_SPEEDUP=2 docker compose up runs it 2x faster.
{reach}"""
PLAIN_USAGE = "#   ./build.sh && docker compose up      (from docker/)\n"
PLAIN_REACH = """\
# The router and the vehicles are published on the host's loopback only, on the ports a native
# swarm uses (SWARM_ROUTER_PORT, SWARM_VEHICLE_<I>_PORT change them), so `groundstation` on
# the host reaches this swarm as it reaches one started by `groundstation up`.
"""
SECURE_USAGE = """\
# The swarm on the secured bus (TLS with client certificates, user/password, router access
# control) and signed MAVLink links. Make the secrets first, once (from docker/):
#
#   groundstation keys init secrets --vehicles {n} --config-root /secrets \\
#       --listen 0.0.0.0:7447 --connect router:7447
#   ./build.sh && docker compose -f compose.secure.yaml up
#
# Each container mounts read-only only the secrets it needs; ca.key stays on the host.
"""


def _q(value: str) -> str:
    """A YAML scalar: JSON's double-quoted strings are valid YAML."""
    return json.dumps(value)


def _flow(items: tuple[str, ...]) -> str:
    return "[" + ", ".join(_q(a) for a in items) + "]"


def compose_services(n: int, scenario, *, swarm: str = DEFAULT_SWARM,
                     secure: bool = False) -> list[Service]:
    """The swarm's services and the ground station flying ``scenario`` (a Scenario); with
    ``secure``, on the secrets mounted at COMPOSE_SECRETS_ROOT."""
    net = Addressing.compose(n)
    secrets = SecretsLayout(COMPOSE_SECRETS_ROOT) if secure else None
    return [*swarm_services(n, net, homes=scenario_homes(scenario, n), swarm=swarm,
                            speedup=COMPOSE_SPEEDUP, secrets=secrets),
            groundstation_service(n, net, scenario=scenario.name, swarm=swarm,
                                  speedup=COMPOSE_SPEEDUP, secrets=secrets)]


# the plain swarm's router and vehicles, published on the host's loopback (render_compose)
HOST_NETWORK = "host-access"


def published_ports(n: int) -> dict[str, str]:
    """Service name -> the port it publishes on 127.0.0.1: the native swarm's defaults
    (docs/architecture.md), each changeable by an environment variable."""
    ports = {"router": f"127.0.0.1:${{SWARM_ROUTER_PORT:-{ZENOH_PORT}}}:{ZENOH_PORT}"}
    for uav_id, port in enumerate(default_vehicle_ports(n), start=1):
        ports[f"vehicle-{uav_id}"] = (f"127.0.0.1:${{SWARM_VEHICLE_{uav_id}_PORT:-{port}}}:"
                                      f"{VEHICLE_BASE_PORT}/udp")
    return ports


def _mount(path: Path) -> str:
    """A read-only bind mount of one of the secrets: docker/secrets/X at /secrets/X."""
    relative = path.relative_to(COMPOSE_SECRETS_ROOT).as_posix()
    return f"{COMPOSE_SECRETS_HOST_DIR}/{relative}:{path.as_posix()}:ro"


def render_compose(services: list[Service], n: int, *, secure: bool = False) -> str:
    """docker/compose.yaml (or, ``secure``, compose.secure.yaml) for these services: one
    image (docker/build.sh builds it: a build by compose would leave its build stage behind),
    one internal network; the plain swarm's router and vehicles also on HOST_NETWORK, only
    for their ports published on the host's loopback."""
    healthy = {s.name for s in services if s.healthcheck}
    published = {} if secure else published_ports(n)
    header = COMPOSE_HEADER.format(
        n=n, flag=" --secure" if secure else "", file=compose_file_name(secure),
        usage=SECURE_USAGE.format(n=n) if secure else PLAIN_USAGE,
        reach="" if secure else PLAIN_REACH)
    lines = [header, 'version: "2.4"', "", "services:"]
    for s in services:
        lines += [f"  {s.name}:", "    image: " + _q(COMPOSE_IMAGE), "    command: " + _flow(s.argv)]
        if s.name in published:
            lines += [f"    networks: [swarm, {HOST_NETWORK}]",
                      "    ports: " + _flow((published[s.name],))]
        else:
            lines.append("    networks: [swarm]")
        volumes = [_mount(p) for p in s.secrets]
        if s.role == "groundstation":
            volumes.insert(0, "./runs:/runs")
            lines.append('    restart: "no"')
        else:
            lines.append("    restart: unless-stopped")
        if volumes:
            lines.append("    volumes: " + _flow(tuple(volumes)))
        if s.healthcheck:
            lines += ["    healthcheck:",
                      "      test: " + _flow(("CMD", *s.healthcheck)),
                      "      interval: 10s", "      timeout: 10s", "      retries: 6",
                      "      start_period: 30s"]
        if s.depends_on:
            lines.append("    depends_on:")
            for dep in s.depends_on:
                cond = "service_healthy" if dep in healthy else "service_started"
                lines += [f"      {dep}:", f"        condition: {cond}"]
    lines += ["", "networks:", "  swarm:",
              "    # the swarm talks only inside this network: no route out of it", "    internal: true"]
    if published:
        lines += [f"  {HOST_NETWORK}:",
                  "    # only for the ports published on the host's loopback: no NAT out of it",
                  "    driver_opts:",
                  "      com.docker.network.bridge.enable_ip_masquerade: " + _q("false")]
    lines.append("")
    return "\n".join(lines)


def compose_file_name(secure: bool) -> str:
    return "compose.secure.yaml" if secure else "compose.yaml"


def demo_compose(n: int = 11, *, secure: bool = False) -> str:
    """The committed docker/compose.yaml (docker/compose.secure.yaml): the demo scenario's
    swarm."""
    from groundstation.scenario import load_scenario

    return render_compose(compose_services(n, load_scenario("demo"), secure=secure), n,
                          secure=secure)


if __name__ == "__main__":
    sys.stdout.write(demo_compose(secure=sys.argv[1:] == ["--secure"]))
