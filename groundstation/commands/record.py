"""`groundstation record --out DIR`: a .tlog per vehicle and, with a bus, a swarm log."""

from __future__ import annotations

import argparse
import asyncio

from agent.stop_signals import StopSignals
from groundstation.command_options import (
    add_bus_options, add_vehicle_options, open_bus, parse_origin, say, signing_keys,
)

HELP = "record a .tlog per vehicle (pymavlink/MAVExplorer readable) and a JSON-lines swarm log of the bus"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="a new (or empty) directory for the recording")
    add_vehicle_options(parser, required=True, timeout_s=10.0)
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: until Ctrl-C or SIGTERM)")
    parser.add_argument("--stream-rate", type=float, default=10.0, metavar="HZ",
                        help="ask ArduPilot vehicles that stream no positions to stream at HZ (0: never ask; default 10)")
    parser.add_argument("--origin", metavar="LAT,LON,ALT", help="swarm origin for the plots (default: the bus's, else the first position)")
    parser.add_argument("--speedup", type=float, default=1.0, metavar="F",
                        help="the run's simulated seconds per wall second, noted for the plots (default 1)")
    add_bus_options(parser)


def run(args: argparse.Namespace) -> int:
    from groundstation.errors import GroundStationError
    from groundstation.record import prepare_out_dir
    from groundstation.vehicle_link import vehicle_urls

    if args.duration is not None and not args.duration > 0:
        raise GroundStationError("--duration must be a positive number of seconds")
    if not args.speedup > 0:
        raise GroundStationError("--speedup must be positive")
    urls = vehicle_urls(args.vehicles, args.count)
    origin = parse_origin(args.origin) if args.origin else None
    keys = signing_keys(args, len(urls))
    out_dir = prepare_out_dir(args.out)
    with StopSignals() as signals, open_bus(args) as bus:
        manifest = asyncio.run(_record(args, urls, out_dir, bus, origin, keys, signals))
    got = [v["sysid"] for v in manifest["vehicles"]]
    say(f"recording in {out_dir}: vehicle(s) {got or 'none'}")
    return 0 if len(got) == len(urls) else 1


async def _record(args, urls, out_dir, bus, origin, keys, signals: StopSignals) -> dict:
    from groundstation.record import record

    stop = asyncio.Event()
    signals.on_stop(asyncio.get_running_loop(), stop.set)
    return await record(urls, out_dir, stop=stop, bus=bus, origin=origin, stream_rate_hz=args.stream_rate,
                        connect_timeout_s=args.timeout, say=say, signing_keys=keys,
                        speedup=args.speedup, duration_s=args.duration)
