"""Options and helpers shared by the ground station's vehicle and bus commands."""

from __future__ import annotations

import argparse
import sys

from agent.command_line import (
    add_signing_key_option,
    add_swarm_option,
    add_zenoh_option,
)


def add_vehicle_options(p: argparse.ArgumentParser, required: bool = False, timeout_s: float = 5.0) -> None:
    """--vehicles URL,... | --count N, --timeout S, --signing-key FILE."""
    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--vehicles", metavar="URL,...", help="vehicle URLs (udpout://127.0.0.1:14560,...)")
    g.add_argument("--count", type=int, metavar="N", help="N simvehicles on their default ports")
    p.add_argument("--timeout", type=float, default=timeout_s, metavar="S",
                   help=f"seconds to wait for each vehicle's heartbeat (default {timeout_s:g})")
    add_signing_key_option(p, check=_check_signing_key, metavar="FILE|DIR",
                           help="MAVLink 2 signing: one key FILE for every vehicle, or the secrets DIR of "
                                "`groundstation keys init`, whose mavlink/uav-I.key signs the I-th vehicle listed")


def _check_signing_key(path: str) -> None:
    """A --signing-key value as signing_keys() reads it: a secrets DIR or a key FILE."""
    from pathlib import Path

    if not Path(path).is_dir():
        from agent.vehicle.link import load_signing_key

        load_signing_key(path)


def signing_key(args: argparse.Namespace) -> bytes | None:
    """The one key of ``--signing-key FILE`` (None without the option)."""
    if not args.signing_key:
        return None
    from agent.vehicle.errors import VehicleError
    from agent.vehicle.link import load_signing_key
    from groundstation.errors import GroundStationError

    try:
        return load_signing_key(args.signing_key)
    except VehicleError as exc:
        raise GroundStationError(str(exc)) from exc


def signing_keys(args: argparse.Namespace, count: int) -> list[bytes | None]:
    """A key per vehicle: the same FILE for all, or DIR's ``mavlink/uav-I.key`` for vehicle I
    (vehicles listed in UAV-id order, as --count gives them)."""
    from pathlib import Path

    if not args.signing_key or not Path(args.signing_key).is_dir():
        return [signing_key(args)] * count
    from agent.vehicle.errors import VehicleError
    from agent.vehicle.link import load_signing_key
    from groundstation.errors import GroundStationError
    from groundstation.keys import SecretsLayout

    layout = SecretsLayout(Path(args.signing_key))
    try:
        return [load_signing_key(layout.signing_key(i)) for i in range(1, count + 1)]
    except VehicleError as exc:
        raise GroundStationError(f"--signing-key {args.signing_key}: {exc}") from exc


def add_bus_options(p: argparse.ArgumentParser, settings: bool = False) -> None:
    """--zenoh (optional: without it the command uses MAVLink only) and --swarm; with
    ``settings`` also --force and --ack-timeout for the settings it sends to the agents."""
    add_zenoh_option(p, default=None, help="the swarm's Zenoh router or a config file; none: MAVLink only")
    add_swarm_option(p)
    if settings:
        # swarm_control.ACK_TIMEOUT_S, written out: importing it would pull zenoh into --help
        p.add_argument("--ack-timeout", type=float, default=15.0, metavar="S",
                       help="seconds to wait for every agent to apply what is sent (default 15)")
        p.add_argument("--force", action="store_true", help="send it even though the agents would refuse it")


def swarm_or_none(args: argparse.Namespace):
    """The running swarm (groundstation.swarm_control) if ``--zenoh`` was given, else None."""
    import contextlib

    if not getattr(args, "zenoh", None):
        return contextlib.nullcontext(None)
    from groundstation.swarm_control import swarm_control

    return swarm_control(args)


def say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def parse_origin(text: str, what: str = "--origin"):
    from groundstation.errors import GroundStationError

    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise GroundStationError(f"{what} {text!r}: expected LAT,LON,ALT in degrees and metres AMSL") from None
    from groundstation.missions import check_position

    check_position(lat, lon, alt, what)
    return (lat, lon, alt)


def open_bus(args: argparse.Namespace):
    """The swarm bus if ``--zenoh`` was given, else a context that yields None."""
    import contextlib

    if not getattr(args, "zenoh", None):
        return contextlib.nullcontext(None)
    from agent.bus.session import BusError, SwarmBus
    from agent.errors import AgentError
    from groundstation.errors import GroundStationError

    try:
        return SwarmBus(args.zenoh, args.swarm).open()
    except (BusError, AgentError) as exc:
        raise GroundStationError(f"--zenoh {args.zenoh}: {exc}") from exc


