"""`groundstation arm|takeoff|start|hold|land|rtl [--ids 1,3,5]`: flight commands for the swarm.

One module serves the six subcommands (``args.command`` says which). A command goes to the
agents as the ``flight`` setting, so an agent that joins later learns what the swarm is doing.
"""

from __future__ import annotations

import argparse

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
    p.add_argument("--alt", type=float, metavar="M", help="takeoff altitude above the origin, metres")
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


def run(args: argparse.Namespace) -> int:
    from groundstation.swarm_control import report, swarm_control

    setting = flight_setting(args.command, alt_m=args.alt, ids=_ids(args.ids))
    with swarm_control(args) as swarm:
        return report(*send_flight(swarm, setting, force=args.force, timeout_s=args.timeout))
