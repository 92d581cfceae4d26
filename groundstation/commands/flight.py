"""`groundstation arm|takeoff|start|hold|land|rtl [--ids 1,3,5]`: flight commands for the swarm.

One module serves the six subcommands (``args.command`` says which). A command goes to the
agents as the ``flight`` setting, so an agent that joins later learns what the swarm is doing.
``takeoff`` then waits until its UAVs are up (each UAV's own state: armed, at the altitude) and
names those that are not, so that `start` after it finds them flying.
"""

from __future__ import annotations

import argparse

# wall seconds; a takeoff to tens of metres at an autopilot's 1-2.5 m/s climb, with arming,
# fits well inside (the agents give a flight command 60 s too)
CLIMB_TIMEOUT_S = 60.0

HELP = {
    "arm": "arm the UAVs",
    "takeoff": "take off to an altitude (and hold there)",
    "land": "land",
    "rtl": "return to launch",
    "hold": "stop and hold position",
    "start": "fly in formation (after takeoff; the formation centre follows the route if set)",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.swarm_control import add_swarm_options

    p.add_argument("--ids", metavar="I,J,...", help="only these UAV ids (default: every UAV)")
    p.add_argument("--alt", type=float, metavar="M", help="takeoff altitude above home, metres")
    p.add_argument("--climb-timeout", type=float, default=CLIMB_TIMEOUT_S, metavar="S",
                   help=f"takeoff: seconds to wait for the UAVs to climb (default {CLIMB_TIMEOUT_S:g})")
    add_swarm_options(p)


def _ids(text: str | None) -> tuple[int, ...]:
    from groundstation.swarm_control import SettingRefused

    if not text:
        return ()
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise SettingRefused(f"--ids {text!r}: expected UAV ids like 1,3,5") from None


def flight_setting(action: str, *, alt_m: float | None = None, ids: tuple[int, ...] = ()):
    """The ``flight`` setting of ``action``, checked before any bus is opened."""
    from agent.bus import payloads as pl
    from groundstation.swarm_control import SettingRefused

    if action == "takeoff" and alt_m is None:
        raise SettingRefused("takeoff needs --alt M")
    try:
        return pl.FlightSetting(action=action, alt_m=alt_m if action == "takeoff" else None, ids=ids)
    except pl.PayloadError as exc:
        raise SettingRefused(f"{action}: {exc}") from None


def send_flight(swarm, setting, *, force: bool = False, timeout_s: float):
    """Send a ``flight_setting`` to ``swarm`` (a SwarmControl): who runs it (an Applied) and
    what it was, for ``report``. The CLI and the web view's buttons (groundstation.web) both
    come here."""
    from groundstation.swarm_control import SettingRefused

    action = setting.action
    if action == "start":  # formation flight is in the swarm frame
        swarm.ensure_origin(timeout_s)
    if setting.ids:
        absent = sorted(set(setting.ids) - swarm.members)
        if absent and not force:
            raise SettingRefused(f"{action}: UAV(s) {absent} are not on the bus "
                                 "(--force sends it anyway)")
        swarm.members &= frozenset(setting.ids)
    applied = swarm.send(setting, force=force, timeout_s=timeout_s)
    who = "UAVs " + ",".join(map(str, setting.ids)) if setting.ids else "every UAV"
    alt = f" to {setting.alt_m:g} m" if action == "takeoff" else ""
    return applied, f"{action}{alt} for {who}"


def wait_climbed(swarm, applied, timeout_s: float) -> list[str]:
    """After a takeoff that ``applied`` says the agents run: wait (up to ``timeout_s``) until
    each of them is up, or its agent has given the takeoff up; a line for each UAV that is not
    up (empty when all are). Up: armed within the vehicles' takeoff tolerance of the
    altitude, or flying formation (where a takeoff changes nothing)."""
    from agent.loop import FLYING_MODES
    from agent.vehicle.state import takeoff_tolerance_m

    alt_m = applied.setting.alt_m
    tolerance_m = takeoff_tolerance_m(alt_m)
    pending = set(applied.applied)
    climbing: set[int] = set()  # seen in mode "takeoff": leaving it short of the altitude is giving up
    failed: dict[int, object] = {}

    def up(s) -> bool:
        return s.mode in FLYING_MODES or (
            s.armed and s.relative_alt_m is not None and abs(s.relative_alt_m - alt_m) <= tolerance_m)

    def settled(states) -> bool:
        for i in list(pending):
            s = states.get(i)
            if s is None:
                continue
            if up(s):
                pending.discard(i)
            elif s.mode == "takeoff":
                climbing.add(i)
            elif i in climbing:
                failed[i] = s
                pending.discard(i)
        return not pending

    swarm.wait_until(settled, timeout_s)
    states = swarm.states
    lines = []
    for i in sorted(pending | set(failed)):
        s = failed.get(i) or states.get(i)
        why = "gave the takeoff up" if i in failed else f"not up after {timeout_s:g} s"
        where = ("no state" if s is None else
                 f"mode {s.mode} (autopilot {s.flight_mode or '?'}), "
                 f"{'armed' if s.armed else 'disarmed'}, "
                 + (f"{s.relative_alt_m:.1f} m above home" if s.relative_alt_m is not None else "height unknown"))
        lines.append(f"takeoff: UAV {i} {why} (wanted {alt_m:g} m): {where}; its agent's log says why")
    return lines


def run(args: argparse.Namespace) -> int:
    import math

    from groundstation.swarm_control import SettingRefused, report, swarm_control

    setting = flight_setting(args.command, alt_m=args.alt, ids=_ids(args.ids))
    if not (math.isfinite(args.climb_timeout) and args.climb_timeout >= 0):
        raise SettingRefused(f"--climb-timeout {args.climb_timeout:g}: expected seconds, 0 or more")
    with swarm_control(args) as swarm:
        applied, what = send_flight(swarm, setting, force=args.force, timeout_s=args.timeout)
        code = report(applied, what)
        if setting.action == "takeoff" and applied.applied:
            not_up = wait_climbed(swarm, applied, args.climb_timeout)
            for line in not_up:
                print(line, flush=True)
            print(f"takeoff: {len(applied.applied) - len(not_up)}/{len(applied.applied)} UAVs "
                  f"up at {setting.alt_m:g} m", flush=True)
            code = max(code, 1 if not_up else 0)
        return code
