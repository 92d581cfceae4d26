"""`groundstation mission upload|download|start|pause|clear`: missions over MAVLink (and the bus).

Vehicles are reached over the ground station's own MAVLink links (--vehicles, --count) or,
with --zenoh and neither, through the swarm: each UAV's agent carries the mission to its
vehicle over its own link and reports the read-back (agent.mission_service).

Exit codes: 0 done on every vehicle; 1 some vehicle did not take the change (for an upload:
each of them kept, or was given back, its old mission); 2 bad input (nothing was sent);
3 some vehicle's mission is unknown (an upload failed and so did restoring its old mission).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

from groundstation.command_options import (
    add_bus_options, add_vehicle_options, open_bus, parse_origin, say, signing_keys, swarm_or_none,
)

HELP = "upload a mission file (.plan, QGC WPL 110) as each vehicle's formation copy; download, start, pause, clear"

DEFAULT_SPACING_M = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = __doc__.split("\n\n", 1)[1]
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    sub = parser.add_subparsers(dest="mission_command", required=True, metavar="ACTION")

    up = sub.add_parser("upload", help="validate FILE and give every vehicle its offset copy, read back and compared")
    up.add_argument("file", metavar="FILE", help="QGroundControl .plan or QGC WPL 110 .waypoints/.txt")
    add_vehicle_options(up)
    up.add_argument("--formation", metavar="SHAPE|FILE", default=None,
                    help="formation of the offsets: v, line, circle, grid, wedge or a .json/.csv of offsets "
                         "(default: the swarm's formation on the bus; required without --zenoh for more than one vehicle)")
    up.add_argument("--spacing", type=float, default=DEFAULT_SPACING_M, metavar="M", help="spacing of a named shape (m)")
    up.add_argument("--heading", type=float, default=0.0, metavar="DEG", help="heading the shape's nose points to")
    up.add_argument("--origin", metavar="LAT,LON,ALT", help="swarm origin (default: the bus's origin, else the mission's home)")
    up.add_argument("--relative", action="store_true",
                    help="move the route so it starts at the swarm's current centre (needs --zenoh)")
    up.add_argument("--speed", type=float, metavar="M/S", help="route speed for the agents (default: the mission's DO_CHANGE_SPEED, else 5)")
    up.add_argument("--keep-partial", action="store_true",
                    help="if some vehicles fail, keep the new mission on those that took it (default: give every vehicle its old one back)")
    up.add_argument("--attempts", type=int, default=3, metavar="N",
                    help="try the whole upload up to N times while it fails only for want of an answer "
                         "(every vehicle then still holds its old mission; default 3)")
    up.add_argument("--dry-run", action="store_true", help="validate and show the per-vehicle copies; send nothing")
    add_bus_options(up, settings=True)

    down = sub.add_parser("download", help="print a vehicle's mission as QGC WPL 110")
    down.add_argument("--id", type=int, required=True, metavar="I", help="UAV id (the vehicle's sysid)")
    add_vehicle_options(down)
    down.add_argument("--out", metavar="FILE", help="write to FILE instead of standard output")
    add_bus_options(down)

    for name, text in (("start", "start (or resume) the mission on every vehicle"),
                       ("pause", "pause the mission: every vehicle holds where it is"),
                       ("clear", "delete the mission on every vehicle")):
        p = sub.add_parser(name, help=text + (
            " (with --zenoh: the agents, flying the route in formation; else the autopilots)" if name != "clear"
            else " (with --zenoh: and the agents' route)"))
        add_vehicle_options(p)
        p.add_argument("--ids", metavar="I,...", help="only these UAV ids")
        add_bus_options(p, settings=True)


def run(args: argparse.Namespace) -> int:
    action = args.mission_command
    if action == "upload":
        return _upload(args)
    if action == "download":
        return _download(args)
    return _flight(args, action)


def _upload(args: argparse.Namespace) -> int:
    from groundstation.missions import load_mission

    mission = load_mission(args.file)  # refuses a bad file before any vehicle or bus is contacted
    with swarm_or_none(args) as swarm:
        return _upload_with(args, mission, swarm)


def _upload_with(args: argparse.Namespace, mission, swarm) -> int:
    import numpy as np

    from agent.maths.shapes import ShapeError, load_shape, resolve_shape, rotate_heading
    from groundstation.errors import GroundStationError
    from groundstation.mission_upload import Outcome, direct_targets, upload_targets
    from groundstation.missions import mission_speed_mps, offset_copy, route_setting
    from groundstation.swarm_control import SettingRefused, report

    through_agents = _through_agents(args, swarm)
    if through_agents:
        ids = sorted(swarm.members)
        n = max(ids, default=1)
    else:
        urls = [] if args.dry_run and not (args.vehicles or args.count) else _vehicle_urls(args)
        n = max(len(urls), 1)  # UAV ids are 1..N (docs/architecture.md)
    if swarm is not None and not args.origin and not args.dry_run:
        swarm.ensure_origin(args.ack_timeout)  # the route goes on the bus in the swarm frame
    current = swarm.current if swarm is not None else {}
    if args.origin:
        origin = parse_origin(args.origin)
    elif "origin" in current:
        o = current["origin"]
        origin = (o.lat_deg, o.lon_deg, o.alt_m)
    elif mission.home is not None:
        origin = mission.home
    else:
        raise GroundStationError("no swarm origin: give --origin LAT,LON,ALT (the mission has no home either)")
    if args.formation:
        try:
            if args.formation.lower().endswith((".json", ".csv")):
                offsets = load_shape(args.formation)  # 2-D or 3-D, one row per UAV id
                if len(offsets) < n:
                    raise ShapeError(f"{args.formation} has {len(offsets)} offsets for {n} vehicles")
            else:
                offsets = resolve_shape(args.formation, n, args.spacing, 2)
        except ShapeError as exc:
            raise GroundStationError(f"--formation: {exc}") from exc
        offsets = rotate_heading(offsets, args.heading)
    elif "formation" in current:
        offsets = np.array(current["formation"].offsets_ned_m, dtype=float)
    elif n == 1:
        offsets = np.zeros((1, 2))
    else:
        raise GroundStationError("no formation offsets: give --formation SHAPE|FILE (or --zenoh to use the swarm's)")
    if args.relative:
        mission = _from_swarm(mission, swarm, offsets, origin)
    speed = args.speed if args.speed is not None else (mission_speed_mps(mission) or 5.0)
    if not speed > 0:
        raise GroundStationError(f"--speed must be a positive number of m/s, got {speed}")
    route = route_setting(mission, origin, speed)
    say(f"{args.file}: {len(mission)} item(s); the formation centre's route has "
        f"{len(route.waypoints_ned_m)} waypoint(s) at {speed:g} m/s")
    if swarm is not None:
        # the agents must be able to fly the route before any vehicle is changed for it
        if not args.dry_run:
            swarm.require_members()
        reason = swarm.refusal(route)
        if reason is not None and not args.force:
            raise SettingRefused(f"route refused, nothing uploaded: {reason} (--force sends it anyway)")
    if args.dry_run:
        for uav_id, offset in enumerate(offsets, start=1):
            first = next(it for it in offset_copy(mission, offset, origin).items if it.has_position)
            print(f"UAV {uav_id}: offset N {offset[0]:+.1f} E {offset[1]:+.1f} m, first waypoint "
                  f"{first.lat_deg:.7f}, {first.lon_deg:.7f}, {first.z:g} m")
        return 0
    if args.attempts < 1:
        raise GroundStationError("--attempts must be at least 1")
    if through_agents:
        from groundstation.mission_bus import AgentTarget

        def targets():
            return [AgentTarget(swarm.bus, i) for i in ids]
    else:
        keys = signing_keys(args, len(urls))

        def targets():
            return direct_targets(urls, keys)
    for attempt in range(1, args.attempts + 1):
        outcome = asyncio.run(upload_targets(targets(), mission, offsets, origin, say=say,
                                             connect_timeout_s=args.timeout, all_or_nothing=not args.keep_partial))
        if not outcome.worth_retrying or attempt == args.attempts:
            break
        say(f"attempt {attempt} of {args.attempts} failed for want of an answer; trying again")
    for v in outcome.vehicles:
        line = f"vehicle {v.sysid if v.sysid is not None else '?'} {v.url}: {v.outcome.value}"
        if v.outcome is Outcome.UPLOADED:
            line += f" ({v.items} items, verified)"
        if v.error:
            line += f": {v.error}"
        print(line)
    lacking = [str(v.sysid if v.sysid is not None else v.url)
               for v in outcome.vehicles if v.outcome is not Outcome.UPLOADED]
    if lacking:
        print(f"mission: not uploaded to UAV(s) {', '.join(lacking)}")
    if outcome.exit_code != 0 or swarm is None:
        return outcome.exit_code
    applied = swarm.send(route, force=True, timeout_s=args.ack_timeout)  # checked above
    return report(applied, f"{len(route.waypoints_ned_m)} waypoints at {speed:g} m/s")


def _from_swarm(mission, swarm, offsets, origin):
    """--relative: the mission moved to start where the swarm's formation is now
    (groundstation.placement)."""
    from groundstation.errors import GroundStationError
    from groundstation.placement import current_reference, mission_from

    if swarm is None:
        raise GroundStationError("--relative needs the swarm's position: give --zenoh ENDPOINT")
    start = current_reference(swarm, offsets)
    say(f"{mission.source}: moved to start where the swarm is, N {start[0]:+.1f} E {start[1]:+.1f} m")
    return mission_from(mission, start, origin)


def _download(args: argparse.Namespace) -> int:
    from agent.vehicle.errors import VehicleError
    from groundstation.missions import format_wpl

    try:
        if args.zenoh and not (args.vehicles or args.count):
            items, home = asyncio.run(_download_through_agent(args))
        else:
            got = asyncio.run(_download_direct(_download_urls(args), args))
            if got is None:
                return 1
            items, home = got
    except VehicleError as exc:
        say(f"vehicle {args.id}: download failed: {exc}")
        return 1
    text = format_wpl(items, home)
    if args.out:
        Path(args.out).write_text(text)
        say(f"vehicle {args.id}: {len(items)} item(s) written to {args.out}")
    else:
        sys.stdout.write(text)
    return 0


def _download_urls(args: argparse.Namespace) -> list[str]:
    from groundstation.vehicle_link import vehicle_urls

    if args.count is not None:
        if not 1 <= args.id <= args.count:
            from groundstation.errors import GroundStationError

            raise GroundStationError(f"--id {args.id} is not one of the {args.count} vehicles")
        return [vehicle_urls(None, args.count)[args.id - 1]]
    return _vehicle_urls(args)


async def _download_direct(urls: list[str], args: argparse.Namespace):
    from agent.vehicle.mission import download_flown

    keys = signing_keys(args, max(len(urls), args.id))
    if len(urls) == 1 and args.count is not None:
        keys = [keys[args.id - 1]]  # --count: the one URL is vehicle I's
    async with _Vehicles(urls, args.timeout, ids=[args.id], signing_keys=keys[: len(urls)]) as vehicles:
        if not vehicles.links:
            say(f"no vehicle with UAV id {args.id} answered")
            return None
        return await download_flown(vehicles.links[0])


async def _download_through_agent(args: argparse.Namespace):
    from agent.bus.payloads import MissionRequest
    from agent.mission_service import items_from_payload
    from groundstation.mission_bus import carried

    with open_bus(args) as bus:
        answer = await carried(bus, MissionRequest(id=_checked_id(args.id), op="download"))
    return items_from_payload(answer.items), answer.home


def _checked_id(uav_id: int) -> int:
    from agent.bus.keys import BusKeyError, check_uav_id
    from groundstation.errors import GroundStationError

    try:
        return check_uav_id(uav_id)
    except BusKeyError as exc:
        raise GroundStationError(f"--id: {exc}") from None


def _vehicle_urls(args: argparse.Namespace) -> list[str]:
    """--vehicles or --count; without either, say that --zenoh reaches the vehicles too."""
    from groundstation.vehicle_link import BadVehicleUrl, vehicle_urls

    try:
        return vehicle_urls(args.vehicles, args.count)
    except BadVehicleUrl as exc:
        if args.vehicles or args.count is not None:
            raise
        raise BadVehicleUrl(f"{exc}, or --zenoh ENDPOINT|FILE to reach them through their agents") from None


def _through_agents(args: argparse.Namespace, swarm) -> bool:
    """The bus without a vehicle list: every UAV's agent carries the mission to its vehicle."""
    return swarm is not None and not (args.vehicles or args.count)


class _Vehicles:
    """Connect to every URL, keep those that answer (and whose id is wanted), close on exit."""

    def __init__(self, urls: list[str], timeout_s: float, ids: list[int] | None = None,
                 signing_keys: list[bytes | None] | None = None) -> None:
        from groundstation.vehicle_link import VehicleLink

        keys = signing_keys or [None] * len(urls)
        self._all = [VehicleLink(url, signing_key=key) for url, key in zip(urls, keys)]
        self._timeout_s = timeout_s
        self._ids = ids
        self.links = []
        self.missing: list[str] = []

    async def __aenter__(self) -> "_Vehicles":
        await asyncio.gather(*(link.open() for link in self._all))
        answers = await asyncio.gather(*(link.wait_heartbeat(self._timeout_s) for link in self._all),
                                       return_exceptions=True)
        for link, answer in zip(self._all, answers):
            if isinstance(answer, BaseException):
                self.missing.append(str(answer))
                say(str(answer))
            elif self._ids is None or link.sysid in self._ids:
                self.links.append(link)
        return self

    async def __aexit__(self, *exc) -> None:
        await asyncio.gather(*(link.close() for link in self._all), return_exceptions=True)


def _flight(args: argparse.Namespace, action: str) -> int:
    from groundstation.errors import GroundStationError

    ids = None
    if args.ids:
        try:
            ids = [int(v) for v in args.ids.split(",")]
        except ValueError:
            raise GroundStationError(f"--ids {args.ids!r}: expected UAV ids like 1,3,5") from None
    if args.zenoh and action != "clear":
        # the agents fly the route in formation: a MISSION_START would take the vehicles off them
        return _flight_on_bus(args, action, ids)
    if args.zenoh and not (args.vehicles or args.count):
        code = _clear_through_agents(args, ids)
    else:
        urls = _vehicle_urls(args)
        code = asyncio.run(_flight_async(urls, args.timeout, ids, action, signing_keys(args, len(urls))))
    if args.zenoh:
        from agent.bus.payloads import RouteSetting

        code = max(code, _send_to_agents(args, RouteSetting(waypoints_ned_m=(), speed_mps=0.0), "no route"))
    return code


def _clear_through_agents(args: argparse.Namespace, ids: list[int] | None) -> int:
    """Every UAV's (or ``ids``') agent clears its vehicle's mission; 1 naming those that did not."""
    from agent.bus.payloads import MissionRequest
    from groundstation.mission_bus import carried

    with swarm_or_none(args) as swarm:
        swarm.require_members()
        wanted = sorted(swarm.members if ids is None else set(ids))

        async def clear_all():
            return await asyncio.gather(*(carried(swarm.bus, MissionRequest(id=_checked_id(i), op="clear"))
                                          for i in wanted), return_exceptions=True)

        results = asyncio.run(clear_all())
    failed = []
    for uav_id, result in zip(wanted, results):
        if isinstance(result, BaseException):
            failed.append(uav_id)
            print(f"vehicle {uav_id} through agent {uav_id}: clear failed: {result}")
        else:
            print(f"vehicle {uav_id} through agent {uav_id}: mission cleared (verified)")
    if failed:
        print(f"mission: not cleared on UAV(s) {', '.join(map(str, failed))}")
    return 1 if failed else 0


def _flight_on_bus(args: argparse.Namespace, action: str, ids: list[int] | None) -> int:
    from agent.bus.payloads import FlightSetting, PayloadError
    from groundstation.swarm_control import SettingRefused

    try:
        setting = FlightSetting(action=action, ids=tuple(ids or ()))
    except PayloadError as exc:
        raise SettingRefused(f"{action}: {exc}") from exc
    who = "every UAV" if not ids else "UAV(s) " + ",".join(map(str, ids))
    return _send_to_agents(args, setting, f"{action} for {who}")


def _send_to_agents(args: argparse.Namespace, setting, what: str) -> int:
    """Check, send and see applied by every agent, as the ground station's other settings."""
    from groundstation.swarm_control import report

    with swarm_or_none(args) as swarm:
        if setting.KIND == "flight" and setting.ids:
            swarm.members &= frozenset(setting.ids)
        return report(swarm.send(setting, force=args.force, timeout_s=args.ack_timeout), what)


async def _flight_async(urls: list[str], timeout_s: float, ids: list[int] | None, action: str,
                        keys: list[bytes | None]) -> int:
    from groundstation.mission_flight import ACTIONS

    async with _Vehicles(urls, timeout_s, ids, keys) as vehicles:
        if ids is not None:
            absent = sorted(set(ids) - {link.sysid for link in vehicles.links})
            if absent:
                say(f"UAV id(s) {absent} did not answer")
        results = await asyncio.gather(*(ACTIONS[action](link) for link in vehicles.links), return_exceptions=True)
        failed = bool(vehicles.missing) and ids is None
        for link, result in zip(vehicles.links, results):
            if isinstance(result, BaseException):
                failed = True
                print(f"vehicle {link.sysid} {link.url}: {action} failed: {result}")
            else:
                print(f"vehicle {link.sysid} {link.url}: {result}")
        if ids is not None and len(vehicles.links) < len(set(ids)):
            failed = True
    return 1 if failed or not vehicles.links else 0
