"""`groundstation up`: start a local swarm and show its status, or fly a scenario and exit.

Natively it starts a Zenoh router, N simulated vehicles (in one simvehicle process, or one
process each with ``--vehicle-processes per-uav``), N agents (a process each, or
``--agents-per-process K`` co-hosted in ceil(N/K) processes; groundstation.swarmspec), the
recorder and the web view (`groundstation web`, its URL printed; ``--no-web`` leaves it out),
each with its log in a new run folder, waits until every UAV reports on the bus, and then
either shows the live status table until Ctrl-C / SIGTERM / ``--duration``, or flies
``--scenario`` and prints its summary. Leaving, it stops every process it started. A process
that dies unexpectedly is restarted (like compose's restart policy) and counted.

``--attach --zenoh ENDPOINT|FILE`` flies a scenario (default ``demo``) on a swarm that is
already running anywhere (started by hand, on real autopilots, or by compose): nothing is
started but the ground station's part. The UAVs are found on the bus, their number from
their presence tokens (ids 1..N), not from ``--vehicles``, and their speedup from their
control period. Its summary's separations are the bus's, unless ``--record-vehicles URL,...``
names the vehicles' MAVLink too: then they are recorded and the summary and figures come from
their own telemetry, as natively. docker/compose.yaml's ground station is this path.

``--secure`` runs the swarm on the secured bus (TLS with client certificates, user/password,
router access control) with signed MAVLink links, from the secrets of ``--secrets DIR`` or,
without it, from new ones made in the run folder. Either way `up` keeps the swarm's settings
for late joiners (groundstation.settings_keeper): on the secure bus only the ground station
may answer a restarted agent's settings query.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import socket
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING

from agent.command_line import add_swarm_option

if TYPE_CHECKING:
    from groundstation.keys import SecretsLayout
    from groundstation.swarmspec import Addressing

HELP = "start a local swarm (vehicles, agents, Zenoh router) with a live status; or fly a scenario"

DEFAULT_VEHICLES = 11
SPEEDUP_TOLERANCE = 0.01  # a given --speedup and the agents' may differ by float rounding only
READY_TIMEOUT_S = 60.0
MAX_RESTARTS = 3
STATUS_PERIOD_S = 1.0
RESEND_S = 2.0
PLOT_TIMEOUT_S = 120.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", type=int, metavar="N",
                        help=f"swarm size (default {DEFAULT_VEHICLES}); with --attach: wait for UAVs "
                             "1..N (default: as many as are present)")
    parser.add_argument("--scenario", metavar="NAME|FILE",
                        help="fly this scenario (a shipped name such as 'demo', or a file) and exit")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="without --scenario: stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--json", action="store_true",
                        help="print the scenario's summary as JSON on stdout (progress on stderr)")
    parser.add_argument("--speedup", type=float, metavar="F",
                        help="simulated seconds per wall second, the same for every process "
                             "(default 1; with --attach: the agents', from their control period)")
    parser.add_argument("--link-loss", type=float, metavar="P",
                        help="override the scenario's per-link loss probability (0..1)")
    add_swarm_option(parser)
    parser.add_argument("--shield", choices=("on", "off"), default=None,
                        help="the safety shield after Algorithm 1 (default: the scenario's, on); "
                             "off flies (17) as the paper has it")
    parser.add_argument("--runs-dir", default="runs", metavar="DIR",
                        help="where the run folder is made (default ./runs)")
    parser.add_argument("--free-ports", action="store_true",
                        help="pick free loopback ports instead of the default ones "
                             "(14560+10*i for vehicles, 7447 for Zenoh)")
    parser.add_argument("--attach", action="store_true",
                        help="do not start a swarm: fly --scenario (default demo) on the one "
                             "running on the bus of --zenoh")
    parser.add_argument("--zenoh", metavar="FILE|ENDPOINT",
                        help="with --attach: the running swarm's Zenoh router, or a Zenoh config "
                             "file (default with --secrets: its ground-station config)")
    parser.add_argument("--record-vehicles", metavar="URL,...",
                        help="with --attach: also record these vehicles' MAVLink (UAV id order), "
                             "for separations and figures from their own telemetry")
    # swarmspec.VEHICLE_PROCESSES, not imported here: --help stays quick
    parser.add_argument("--vehicle-processes", choices=("one", "per-uav"), default="one",
                        help="run every simulated vehicle in one simvehicle process (default: "
                             "each still its own MAVLink system and port, a tenth of the CPU), "
                             "or one process per vehicle (per-uav: one can be killed alone)")
    parser.add_argument("--agents-per-process", type=int, default=1, metavar="K",
                        help="co-host K UAVs' agents in each agent process (swarm-agent --ids: one "
                             "event loop and one Zenoh session for the K, each UAV still its own "
                             "on the bus); default 1, a process per agent")
    parser.add_argument("--all-states", action="store_true",
                        help="every agent takes every UAV's states (swarm-agent --all-states), not "
                             "only its neighbours' and those within reach: a comparison")
    parser.add_argument("--ready-timeout", type=float, default=READY_TIMEOUT_S, metavar="S",
                        help=f"how long each process may take to be ready (default "
                             f"{READY_TIMEOUT_S:.0f} s)")
    parser.add_argument("--web-listen", default="127.0.0.1:8000", metavar="HOST:PORT",
                        help="where the web view is served (default 127.0.0.1:8000; with "
                             "--free-ports a free loopback port)")
    parser.add_argument("--no-web", action="store_true",
                        help="do not start the web view (--attach never starts one)")
    parser.add_argument("--secure", action="store_true",
                        help="the secured bus (TLS, client certificates, passwords, access "
                             "control) and signed MAVLink links; the secrets are made in the "
                             "run folder unless --secrets is given")
    parser.add_argument("--secrets", metavar="DIR",
                        help="use these secrets of `groundstation keys init` (implies --secure; "
                             "the Zenoh port is the one they were made for)")


def _check_args(args: argparse.Namespace) -> None:
    from groundstation.errors import GroundStationError

    if args.vehicles is not None and not 1 <= args.vehicles <= 254:
        raise GroundStationError(f"--vehicles must be 1..254, got {args.vehicles}")
    if not args.attach and (args.zenoh or args.record_vehicles):
        raise GroundStationError("--zenoh and --record-vehicles go with --attach (without it, up "
                                 "starts its own swarm and bus)")
    if args.speedup is not None and not (math.isfinite(args.speedup) and 0 < args.speedup <= 100):
        raise GroundStationError(f"--speedup must be in (0, 100], got {args.speedup}")
    if args.link_loss is not None and not 0.0 <= args.link_loss <= 1.0:
        raise GroundStationError(f"--link-loss must be in [0, 1], got {args.link_loss}")
    if args.duration is not None and not args.duration > 0:
        raise GroundStationError(f"--duration must be > 0, got {args.duration}")
    if args.json and not args.scenario:
        raise GroundStationError("--json prints a scenario's summary: give --scenario too")
    if args.attach and args.secure and not args.secrets:
        raise GroundStationError("--attach --secure: give --secrets DIR, the swarm's secrets "
                                 "(compose mounts them at /secrets)")
    if args.agents_per_process != 1 and (args.attach or args.secure or args.secrets):
        raise GroundStationError("--agents-per-process goes with a swarm up starts on the plain "
                                 "bus (not --attach; on --secure each agent's credentials are its own)")
    if not 1 <= args.agents_per_process <= 254:
        raise GroundStationError(f"--agents-per-process must be 1..254, got {args.agents_per_process}")
    if args.attach and not (args.zenoh or args.secrets):
        raise GroundStationError("--attach: give --zenoh ENDPOINT|FILE, the running swarm's Zenoh "
                                 "router or a Zenoh config file")


def free_ports(count: int, kind: int) -> list[int]:
    """``count`` distinct free loopback ports of a socket kind (held until all are chosen)."""
    socks = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, kind)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def run(args: argparse.Namespace) -> int:
    from agent.bus.session import SwarmBus
    from agent.stop_signals import StopSignals
    from groundstation import swarmspec
    from groundstation.launcher import Supervisor, make_run_dir
    from groundstation.scenario import load_scenario
    from groundstation.settings_keeper import SettingsKeeper

    started_s = time.monotonic()
    _check_args(args)
    scenario = load_scenario(args.scenario) if args.scenario else load_scenario("demo")
    if args.shield is not None:
        scenario = scenario.with_shield(args.shield == "on")
    if args.attach:
        return _attach(args, scenario, started_s)
    n = args.vehicles or DEFAULT_VEHICLES
    if args.speedup is None:
        args.speedup = 1.0
    origin = (scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m)
    speedup = f"{args.speedup:g}"
    if args.free_ports:
        net = swarmspec.Addressing.native(tuple(free_ports(n, socket.SOCK_DGRAM)),
                                          free_ports(1, socket.SOCK_STREAM)[0])
    else:
        net = swarmspec.Addressing.native(swarmspec.default_vehicle_ports(n),
                                          swarmspec.ZENOH_PORT)
    secrets = None
    if args.secrets:
        secrets, net = _given_secrets(Path(args.secrets), args, net, n)
    run_dir = make_run_dir(Path(args.runs_dir), scenario.name if args.scenario else "swarm")
    log = sys.stderr
    print(f"run folder {run_dir}", file=log, flush=True)
    if args.secure and secrets is None:
        secrets = _new_secrets(run_dir / "secrets", args, net, n)
    if secrets is not None:
        print(f"secure bus: give ground-station commands --zenoh {secrets.groundstation_config}"
              f" (and --signing-key {secrets.root} for vehicle links)", file=log, flush=True)

    # A stop signal only sets a flag (agent.stop_signals); the work below ends at its next check
    # point (a ready wait, a status refresh, a scenario tick) with SystemExit(128 + signal),
    # which unwinds the `with` blocks: the bus closes and the supervisor stops its children.
    with StopSignals() as signals:
        sup = Supervisor(run_dir, checkpoint=signals.exit_if_stopping)
        try:
            with ExitStack() as stack:
                stack.enter_context(sup)
                t0 = time.monotonic()
                services = swarmspec.swarm_services(
                    n, net, homes=swarmspec.scenario_homes(scenario, n), swarm=args.swarm,
                    speedup=speedup, secrets=secrets, vehicle_processes=args.vehicle_processes,
                    agents_per_process=min(args.agents_per_process, n), all_states=args.all_states)
                for role in ("router", "vehicle", "agent"):
                    sup.start_all([s.process() for s in services if s.role == role],
                                  args.ready_timeout)
                    print(f"{role} processes ready", file=log, flush=True)
                zenoh = net.zenoh_endpoint if secrets is None else str(secrets.groundstation_config)
                recorder = _start_recorder(
                    sup, args, [net.vehicle_url(i) for i in range(1, n + 1)], zenoh, run_dir,
                    origin, secrets)
                if not args.no_web:
                    _start_web(sup, args, zenoh, log)
                print(f"{len(sup.children)} processes started in {time.monotonic() - t0:.1f} s; "
                      f"logs in {sup.log_dir}", file=log, flush=True)
                bus = stack.enter_context(SwarmBus(zenoh, args.swarm))
                SettingsKeeper(bus).start()  # before the first setting is published
                watchdog = _Watchdog(sup, log, {c.name for c in sup.children} - {recorder.name},
                                     signals)
                if args.scenario:
                    code = _fly(args, scenario, bus, n, run_dir, watchdog, recorder, started_s)
                else:
                    code = _status(args, scenario, bus, n, watchdog, signals)
        finally:
            print(f"{len(sup.children)} processes stopped", file=log, flush=True)
        # a signal during the last steps (the recorder's stop, the plots) still says so
        return signals.exit_code if signals.stopping else code


def _start_recorder(sup, args, vehicle_urls: list[str], zenoh: str, run_dir: Path, origin,
                    secrets: SecretsLayout | None):
    """The recorder of the vehicles' MAVLink and the bus, started and ready."""
    from groundstation import swarmspec

    recorder = sup.start(swarmspec.recorder_service(
        vehicle_urls, zenoh, out_dir=str(run_dir / "recording"), swarm=args.swarm,
        origin=origin, speedup=f"{args.speedup:g}", secrets=secrets).process())
    sup.wait_ready([recorder], args.ready_timeout)
    return recorder


def _start_web(sup, args, zenoh: str, log) -> None:
    """The web view (`groundstation web`) of the swarm's bus, started and ready; its URL printed."""
    from groundstation import swarmspec
    from groundstation.commands.web import parse_listen

    host, port = parse_listen(args.web_listen)
    if args.free_ports:
        port = free_ports(1, socket.SOCK_STREAM)[0]
    web = sup.start(swarmspec.web_service(zenoh, swarm=args.swarm, listen=f"{host}:{port}").process())
    sup.wait_ready([web], args.ready_timeout)
    shown = f"[{host}]" if ":" in host else host
    print(f"web view http://{shown}:{port}/", file=log, flush=True)


def _attach(args: argparse.Namespace, scenario, started_s: float) -> int:
    """Fly ``scenario`` on the swarm running on the bus of ``--zenoh`` (see the module's doc)."""
    from agent.bus.session import BusError, SwarmBus
    from agent.errors import AgentError
    from agent.stop_signals import StopSignals
    from groundstation.errors import GroundStationError
    from groundstation.launcher import Supervisor, make_run_dir
    from groundstation.scenario_run import find_uavs, swarm_speedup
    from groundstation.settings_keeper import SettingsKeeper
    from groundstation.vehicle_link import vehicle_urls

    secrets = _given_secrets(Path(args.secrets), args, None, args.vehicles)[0] if args.secrets else None
    zenoh = args.zenoh or str(secrets.groundstation_config)
    record = vehicle_urls(args.record_vehicles, None) if args.record_vehicles else None
    log = sys.stderr
    with StopSignals() as signals, ExitStack() as stack:
        try:
            bus = stack.enter_context(SwarmBus(zenoh, args.swarm))
        except (BusError, AgentError) as exc:
            raise GroundStationError(f"--zenoh {zenoh}: {exc}") from None
        n = find_uavs(bus, args.vehicles, args.ready_timeout)
        running = swarm_speedup(bus, args.ready_timeout)
        signals.exit_if_stopping()
        if args.speedup is None:
            args.speedup = running
        elif not math.isclose(args.speedup, running, rel_tol=SPEEDUP_TOLERANCE):
            raise GroundStationError(f"--speedup {args.speedup:g}: the agents run at speedup "
                                     f"{running:g} (their control period); give --speedup "
                                     f"{running:g} or leave it out")
        if record is not None and len(record) != n:
            raise GroundStationError(f"--record-vehicles names {len(record)} vehicle(s), "
                                     f"the swarm has {n} UAVs")
        print(f"attached to swarm {args.swarm!r} on {zenoh}: UAVs 1..{n} present, "
              f"speedup {args.speedup:g}", file=log, flush=True)
        run_dir = make_run_dir(Path(args.runs_dir), scenario.name)
        print(f"run folder {run_dir}", file=log, flush=True)
        sup = stack.enter_context(Supervisor(run_dir, checkpoint=signals.exit_if_stopping))
        recorder = None
        if record is not None:
            origin = (scenario.origin.lat_deg, scenario.origin.lon_deg, scenario.origin.alt_m)
            recorder = _start_recorder(sup, args, record, zenoh, run_dir, origin, secrets)
        SettingsKeeper(bus).start()  # before the first setting is published
        code = _fly(args, scenario, bus, n, run_dir, _Watchdog(sup, log, set(), signals),
                    recorder, started_s)
        return signals.exit_code if signals.stopping else code


def _new_secrets(out_dir: Path, args: argparse.Namespace, net: Addressing, n: int) -> SecretsLayout:
    """Secrets for this run's swarm, its router listening where ``net`` says."""
    from groundstation.keys import Endpoint, SwarmSecretsSpec, init_secrets

    layout = init_secrets(out_dir, SwarmSecretsSpec(
        vehicles=n, swarm=args.swarm,
        listen=Endpoint(net.listen_host, net.zenoh_port)))
    print(f"secrets made in {layout.root}", file=sys.stderr, flush=True)
    return layout


def _given_secrets(root: Path, args: argparse.Namespace, net: Addressing | None,
                   vehicles: int | None) -> tuple[SecretsLayout, Addressing | None]:
    """The secrets of ``--secrets DIR`` and the addressing they fix (the router's port),
    after checking they were made for this swarm and for paths seen here."""
    from groundstation.errors import GroundStationError
    from groundstation.keys import Endpoint, KeysError, SecretsLayout

    layout = SecretsLayout(root.resolve())
    try:
        manifest = json.loads(layout.manifest.read_text())
        gs_config = json.loads("".join(
            line for line in layout.groundstation_config.read_text().splitlines(keepends=True)
            if not line.lstrip().startswith("//")))
        ca_seen = Path(gs_config["transport"]["link"]["tls"]["root_ca_certificate"])
        swarm, uav_ids = manifest["swarm"], set(manifest["uav_ids"])
        listen = Endpoint.parse(manifest["router_listen"].split("/", 1)[1])
    except (OSError, ValueError, KeyError, TypeError, IndexError, KeysError) as exc:
        raise GroundStationError(
            f"--secrets {root}: not the secrets of `groundstation keys init` ({exc})") from None
    if swarm != args.swarm:
        raise GroundStationError(f"--secrets {root} are for swarm {swarm!r}, not "
                                 f"{args.swarm!r} (give --swarm {swarm})")
    if vehicles is not None and not set(range(1, vehicles + 1)) <= uav_ids:
        raise GroundStationError(f"--secrets {root} hold keys for UAVs {sorted(uav_ids)}, not "
                                 f"for 1..{vehicles}")
    if not ca_seen.is_file():
        raise GroundStationError(
            f"--secrets {root}: its configs name {ca_seen}, which is not here (made with "
            "another --config-root, e.g. for containers?)")
    if net is None:  # attached: the swarm's router is where --zenoh says
        return layout, None
    return layout, dataclasses.replace(net, zenoh_port=listen.port)


class _Watchdog:
    """Restarts a process of the swarm (router, vehicle, agent) that died, at most
    MAX_RESTARTS times each; the recorder is not restarted (its folder is taken). Its check,
    made at every status refresh and scenario tick, is also where a stop signal ends `up`."""

    def __init__(self, sup, log, names: set[str], signals):
        self.sup = sup
        self.log = log
        self.names = names
        self.signals = signals
        self.restarts: dict[str, int] = {}

    def check(self, _watch=None) -> None:
        from groundstation.errors import GroundStationError

        self.signals.exit_if_stopping()
        for child in self.sup.exited():
            if child.name not in self.names:
                continue
            count = self.restarts.get(child.name, 0)
            if count >= MAX_RESTARTS:
                raise GroundStationError(
                    f"{child.name} keeps dying (restarted {count} times); log "
                    f"{child.log_path}:\n{child.tail()}")
            self.restarts[child.name] = count + 1
            print(f"{child.name} exited with code {child.popen.returncode}: restarting",
                  file=self.log, flush=True)
            self.sup.restart(child)


def _fly(args, scenario, bus, n, run_dir, watchdog, recorder, started_s: float) -> int:
    from groundstation.scenario_run import ScenarioRun

    flight = ScenarioRun(scenario, bus, n, args.speedup, link_loss=args.link_loss,
                         on_tick=watchdog.check)
    summary = flight.run()
    summary["restarts"] = dict(watchdog.restarts)
    summary["run_dir"] = str(run_dir.resolve())
    summary["recording"] = None
    summary["figures"] = []
    if recorder is not None:
        # the recording is complete once its recorder has stopped; the figures come from it
        watchdog.sup.stop_child(recorder)
        summary["recording"] = str((run_dir / "recording").resolve())
        _vehicle_separations(summary, run_dir / "recording", scenario)
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))  # kept if plots fail
        summary["figures"], error = _figures(run_dir)
        if error:  # the flight's summary stands without its pictures
            summary["figures_error"] = error
            print(f"up: {error}", file=sys.stderr, flush=True)
    # from `up` to here; stopping the processes takes a few seconds more
    summary["wall_time_s"] = round(time.monotonic() - started_s, 1)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        print(json.dumps(summary, indent=1), flush=True)
    return 0 if summary["ok"] else 1


def _vehicle_separations(summary: dict, recording: Path, scenario) -> None:
    """The summary's UAV separations and collisions by the vehicles' own telemetry (see
    groundstation.separations), the bus's kept as ``bus_*``; ``ok`` again from them. The
    intruder, which exists only on the bus, is still measured from the bus states."""
    from groundstation.recording import load_recording
    from groundstation.scenario_run import LANDED_ALT_M, summary_ok
    from groundstation.separations import closest_approaches

    closest = closest_approaches(load_recording(recording), scenario.collision_distance_m, LANDED_ALT_M)
    summary["bus_min_separation_m"] = summary["min_separation_m"]
    summary["bus_collisions"] = summary["collisions"] - summary["intruder_collisions"]
    summary["min_separation_m"] = (round(closest.min_separation_m, 2)
                                   if math.isfinite(closest.min_separation_m) else None)
    summary["closest_pair"] = list(closest.pair) if closest.pair else None
    summary["collisions"] = summary["intruder_collisions"] + closest.collisions
    summary["ok"] = summary_ok(summary, bool(scenario.intruders))


def _figures(run_dir: Path) -> tuple[list[str], str | None]:
    """`groundstation plot` of the recording into ``run_dir/figures``: the figures' paths, and
    what went wrong if plotting failed or took over PLOT_TIMEOUT_S (then no figures).

    A child process, so that its output (one path a line) stays off this command's stdout.
    """
    import subprocess

    from groundstation.launcher import die_with_parent
    from groundstation.swarmspec import program_path

    log = run_dir / "logs" / "plot.log"
    try:
        done = subprocess.run(
            [program_path("groundstation"), "plot", str(run_dir / "recording"),
             "--out", str(run_dir / "figures")],
            capture_output=True, text=True, timeout=PLOT_TIMEOUT_S, preexec_fn=die_with_parent())
    except subprocess.TimeoutExpired as exc:
        log.write_text(f"{exc.stdout or ''}{exc.stderr or ''}\nkilled after {PLOT_TIMEOUT_S:g} s\n")
        return [], f"plotting the recording took over {PLOT_TIMEOUT_S:g} s and was stopped; log {log}"
    log.write_text(done.stdout + done.stderr)
    if done.returncode != 0:
        return [], f"plotting the recording failed (exit {done.returncode}); log {log}: {done.stderr[-500:]}"
    return [str(Path(line).resolve()) for line in done.stdout.splitlines() if line.strip()], None


def _status(args, scenario, bus, n, watchdog, signals) -> int:
    """Show the status table until Ctrl-C, SIGTERM or --duration."""
    import threading

    from agent.bus import payloads as pl
    from groundstation.errors import GroundStationError
    from groundstation.status_table import render_status
    from groundstation.step_timing import step_timing

    stats: dict[int, pl.UavStats] = {}
    stats_lock = threading.Lock()

    def on_stats(st: pl.UavStats, _recv_s: float) -> None:
        with stats_lock:
            stats[st.id] = st

    t0 = time.monotonic()
    # the table shows each UAV's newest state once a second: decoded then, not each as it comes
    # (at 10 Hz control, ten a second per UAV)
    states = bus.newest_states()
    bus.on_stats(on_stats)
    # a swarm that is up is ready to fly: it knows its origin, shape and links (agents
    # report before they have an origin: a UAV counts once it runs this one)
    settings = [dataclasses.replace(s, revision=pl.new_revision()) for s in scenario.settings(n)]
    origin = next(s for s in settings if isinstance(s, pl.OriginSetting))

    def running(state: pl.UavState) -> bool:
        return state.revisions.get("origin", -1) >= origin.revision

    ready_by = time.monotonic() + args.ready_timeout
    while True:
        for setting in settings:  # again for an agent that missed them: same revision, no-op
            bus.publish(setting)
        if states.wait_for(lambda now: sum(map(running, now.values())) >= n or signals.stopping,
                           min(RESEND_S, max(0.0, ready_by - time.monotonic()))):
            break
        signals.exit_if_stopping()
        if time.monotonic() >= ready_by:
            raise GroundStationError(
                f"only {sum(map(running, states.read().values()))} of {n} UAVs report in the swarm's frame after "
                f"{args.ready_timeout:.0f} s; see the agents' logs")
    signals.exit_if_stopping()
    print(f"swarm up: all {n} UAVs reporting {time.monotonic() - t0:.1f} s after the bus "
          "opened", file=sys.stderr, flush=True)
    offsets = next(s for s in settings if isinstance(s, pl.FormationSetting)).offsets_ned_m
    tty = sys.stdout.isatty()
    deadline = None if args.duration is None else time.monotonic() + args.duration
    while deadline is None or time.monotonic() < deadline:
        watchdog.check()
        now_states = states.read()
        with stats_lock:
            timing = step_timing(list(stats.values())).line()
        table = render_status(now_states, time.time(), offsets, expected=n) + "\n" + timing
        if tty:
            sys.stdout.write("\x1b[H\x1b[J" + table + "\n(Ctrl-C stops the swarm)\n")
        else:
            sys.stdout.write(table + "\n\n")
        sys.stdout.flush()
        signals.wait(STATUS_PERIOD_S if deadline is None
                     else max(0.0, min(STATUS_PERIOD_S, deadline - time.monotonic())))
    return 0
