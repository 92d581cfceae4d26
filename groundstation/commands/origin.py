"""`groundstation origin set LAT,LON,ALT | --from-uav I` and `origin show`: the swarm origin.

Every position on the bus is NED metres about the swarm origin (an ``origin`` setting). With
none set, the first command that needs one takes it from the lowest-id UAV
(:meth:`groundstation.swarm_control.SwarmControl.ensure_origin`); this command sets it by
hand. Moving it under a flying swarm moves every position the agents fly to (formation
altitude, route, intruder tracks), so that is refused unless ``--force``.
"""

from __future__ import annotations

import argparse

HELP = "set the swarm origin (LAT,LON,ALT or a UAV's home) or show it"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.swarm_control import add_swarm_options

    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    s = sub.add_parser("set", help="set the swarm origin; every agent must run it",
                       description="Set the swarm origin; refused while a UAV flies unless --force. "
                                   "(groundstation origin set -35.36,149.16,584).")
    where = s.add_mutually_exclusive_group(required=True)
    where.add_argument("position", nargs="?", metavar="LAT,LON,ALT",
                       help="degrees and metres above mean sea level")
    where.add_argument("--from-uav", type=int, metavar="I",
                       help="UAV I's home (else its current global position)")
    add_swarm_options(s)
    show = sub.add_parser("show", help="the swarm's origin and which UAVs run it (exit 1: none set)")
    add_swarm_options(show, force=False, timeout=False)


def _show(swarm) -> int:
    from groundstation.status_table import unplaced_reason
    from groundstation.swarm_control import STATE_WAIT_S

    swarm.require_members()
    swarm.wait_states(STATE_WAIT_S)
    origin = swarm.current.get("origin")
    states = dict(swarm.states)
    if origin is None:
        print("origin: none set (the first start, formation set, route or intruder takes the "
              "lowest-id UAV's home; or `groundstation origin set`)")
        code = 1
    else:
        running = sorted(i for i, s in states.items() if s.revisions.get("origin", -1) >= origin.revision)
        print(f"origin: {origin.lat_deg:.7f},{origin.lon_deg:.7f},{origin.alt_m:.2f} m AMSL "
              f"(revision {origin.revision}, from {origin.sender}); running on "
              f"{len(running)}/{len(swarm.members)} UAVs")
        code = 0
    for uav_id in sorted(swarm.members):
        s = states.get(uav_id)
        if s is None:
            print(f"UAV {uav_id}: no state yet")
            continue
        home = s.home
        where = (f"home {home.lat_deg:.7f},{home.lon_deg:.7f},{home.alt_amsl_m:.1f}" if home is not None
                 else "no home yet")
        why = unplaced_reason(s)
        if why is None:
            north, east, down = s.pos_ned_m
            print(f"UAV {uav_id}: {where}; N {north:.1f} E {east:.1f} alt {-down:.1f} m")
        else:
            print(f"UAV {uav_id}: {where}; no swarm-frame position: {why}")
    return code


def _set(args: argparse.Namespace, swarm) -> int:
    from agent.bus import payloads as pl
    from groundstation.command_options import parse_origin
    from groundstation.swarm_control import STATE_WAIT_S, SettingRefused, origin_from, report

    swarm.require_members()
    swarm.wait_states(STATE_WAIT_S)
    if args.from_uav is not None:
        pick = origin_from(dict(swarm.states), args.from_uav)
        if pick is None:
            why = ("is not on the bus" if args.from_uav not in swarm.members else
                   "reports neither a home nor a position")
            raise SettingRefused(f"origin set --from-uav {args.from_uav}: UAV {args.from_uav} {why}")
        setting, what = pick.setting(), pick.describe()
    else:
        lat, lon, alt = parse_origin(args.position, "origin set")
        setting = pl.OriginSetting(lat_deg=lat, lon_deg=lon, alt_m=alt)
        what = f"{lat:.7f},{lon:.7f},{alt:.1f}"
    flying = swarm.flying_ids()
    if flying and not args.force:
        raise SettingRefused(
            f"origin set: UAV(s) {', '.join(map(str, flying))} fly: a new origin moves every "
            "position they fly to (formation altitude, route, intruders); land first, or --force")
    return report(swarm.send(setting, force=args.force, timeout_s=args.timeout), f"{what} m AMSL")


def run(args: argparse.Namespace) -> int:
    from groundstation.swarm_control import swarm_control

    with swarm_control(args) as swarm:
        return _set(args, swarm) if args.action == "set" else _show(swarm)
