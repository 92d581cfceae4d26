"""`groundstation intruder inject|clear`: a moving obstacle for the swarm to avoid.

``--toward-swarm`` aims a straight track at the swarm's current centre, and ``--relative``
takes ``--from`` or a file's points as metres from it (groundstation.placement), for an
operator who means "at the swarm" wherever it has flown to.

The track goes on the bus (``swarm/<s>/intruder/<name>``, what every agent senses) and, with
``--vehicles``/``--count``, to the vehicles as ADSB_VEHICLE, as traffic an ADS-B receiver on
board would report. It is played in simulated time (``--speedup``, the run's factor) and
withdrawn at its end unless ``--keep``.
"""

from __future__ import annotations

import argparse

HELP = "inject an intruder track (straight or scripted from a file), or clear one"
DEFAULT_NAME = "intruder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.command_options import add_vehicle_options
    from groundstation.swarm_control import add_swarm_options

    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    i = sub.add_parser("inject", help="play a track")
    src = i.add_mutually_exclusive_group(required=True)
    src.add_argument("--from", dest="start", metavar="N,E[,D]", help="start, swarm-frame metres")
    src.add_argument("--file", metavar="TRACK", help="scripted track: .json or .csv of t_s,north,east[,down]")
    src.add_argument("--toward-swarm", action="store_true",
                     help="a straight track through the swarm's current centre (its UAVs' states on the bus)")
    i.add_argument("--velocity", metavar="VN,VE[,VD]", help="straight track's velocity, m/s")
    i.add_argument("--relative", action="store_true",
                   help="--from and the --file points are metres from the swarm's current centre, not from its origin")
    i.add_argument("--from-distance", type=float, default=60.0, metavar="M",
                   help="--toward-swarm: start this far from the centre (default 60)")
    i.add_argument("--bearing", type=float, default=270.0, metavar="DEG",
                   help="--toward-swarm: compass bearing of the start seen from the centre "
                        "(default 270: from the west, across a V that points north)")
    i.add_argument("--speed", type=float, default=4.0, metavar="M/S", help="--toward-swarm: speed (default 4)")
    i.add_argument("--duration", type=float, default=None, metavar="S",
                   help="straight track's length in simulated seconds (default 30; --toward-swarm: "
                        "to the centre and as far beyond)")
    i.add_argument("--radius", type=float, default=None, metavar="M", help="obstacle radius (default 1)")
    i.add_argument("--name", default=None, help=f"track name (default {DEFAULT_NAME!r})")
    i.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="updates per second (default 10)")
    i.add_argument("--speedup", type=float, default=1.0, metavar="F", help="the run's simulation speed-up")
    i.add_argument("--keep", action="store_true", help="leave the last position on the bus at the end")
    add_vehicle_options(i)
    add_swarm_options(i, force=False, timeout=False)
    c = sub.add_parser("clear", help="withdraw a track")
    c.add_argument("--name", default=DEFAULT_NAME)
    add_swarm_options(c, force=False, timeout=False)


def _track(args: argparse.Namespace):
    """The track as given (about the origin; about the point 0 when it is to be placed
    relative to the swarm, see _placed), its name and radius."""
    from groundstation.intruders import StraightTrack, TrackError, load_track, parse_vector
    from groundstation.placement import track_toward

    if args.velocity and not args.start:
        raise TrackError("--velocity goes with --from")
    radius_m = args.radius if args.radius is not None else 1.0
    if args.file:
        track, meta = load_track(args.file)
        return track, args.name or meta.get("name", DEFAULT_NAME), args.radius or meta.get("radius_m", 1.0)
    if args.toward_swarm:
        track = track_toward(distance_m=args.from_distance, speed_mps=args.speed,
                             bearing_deg=args.bearing, duration_s=args.duration)
        return track, args.name or DEFAULT_NAME, radius_m
    if not args.velocity:
        raise TrackError("--from needs --velocity VN,VE[,VD]")
    duration_s = 30.0 if args.duration is None else args.duration
    if not duration_s > 0:
        raise TrackError("--duration must be positive")
    track = StraightTrack(parse_vector(args.start, "--from"), parse_vector(args.velocity, "--velocity"),
                          duration_s)
    return track, args.name or DEFAULT_NAME, radius_m


def _placed(args: argparse.Namespace, track, swarm):
    """With --toward-swarm or --relative: the track moved to the swarm's current centre."""
    if not (args.toward_swarm or args.relative):
        return track
    from groundstation.placement import current_centre, moved

    centre = current_centre(swarm)
    print("intruder: the swarm's centre is at N,E,D " + ", ".join(f"{c:.1f}" for c in centre) + " m",
          flush=True)
    return moved(track, centre)


async def _play(bus, track, name, radius_m, args, links, origin) -> int:
    import asyncio
    import time

    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from agent.bus import payloads as pl
    from groundstation.intruders import adsb_vehicle

    loop = asyncio.get_running_loop()
    period_s = 1.0 / args.rate
    t0 = next_t = loop.time()
    updates = 0
    while True:
        t_sim = (loop.time() - t0) * args.speedup
        pos, vel = track.at(min(t_sim, track.duration_s))
        bus.publish(pl.IntruderTrack(name=name, pos_ned_m=tuple(pos), vel_ned_mps=tuple(vel),
                                     radius_m=radius_m, stamp_s=time.time()))
        if links:
            msg = mavlink2.MAVLink_adsb_vehicle_message(**adsb_vehicle(name, pos, vel, origin))
            for link in links:
                link.send(msg)
        updates += 1
        if t_sim >= track.duration_s:
            return updates
        next_t += period_s
        await asyncio.sleep(max(0.0, next_t - loop.time()))


async def _inject(args, swarm, track, name, radius_m) -> int:
    import contextlib

    from groundstation.command_options import signing_key
    from groundstation.vehicle_link import VehicleLink, vehicle_urls

    urls = vehicle_urls(args.vehicles, args.count) if (args.vehicles or args.count) else []
    origin = None
    if urls:
        setting = swarm.current.get("origin")
        if setting is None:
            from groundstation.intruders import TrackError

            raise TrackError("ADS-B to vehicles needs the swarm origin, and the swarm runs none")
        origin = (setting.lat_deg, setting.lon_deg, setting.alt_m)
    async with contextlib.AsyncExitStack() as stack:
        links = [await stack.enter_async_context(VehicleLink(u, signing_key=signing_key(args))) for u in urls]
        updates = await _play(swarm.bus, track, name, radius_m, args, links, origin)
    if not args.keep:
        swarm.bus.clear_intruder(name)
    return updates


def run(args: argparse.Namespace) -> int:
    import asyncio

    from agent.bus import payloads as pl
    from groundstation.intruders import TrackError
    from groundstation.swarm_control import swarm_control

    if args.action == "clear":
        with swarm_control(args) as swarm:
            swarm.bus.clear_intruder(args.name)
        print(f"intruder {args.name}: cleared", flush=True)
        return 0
    if not args.rate > 0 or not args.speedup > 0:
        raise TrackError("--rate and --speedup must be positive")
    track, name, radius_m = _track(args)
    try:
        pl.IntruderTrack(name=name, pos_ned_m=(0.0, 0.0, 0.0), vel_ned_mps=(0.0, 0.0, 0.0),
                         radius_m=radius_m, stamp_s=0.0)
    except pl.PayloadError as exc:
        raise TrackError(f"intruder: {exc}") from None
    with swarm_control(args) as swarm:
        swarm.ensure_origin()  # the track is flown in the swarm frame
        track = _placed(args, track, swarm)
        where = f" and {args.vehicles or args.count} vehicle(s) as ADS-B" if (args.vehicles or args.count) else ""
        print(f"intruder {name}: playing {track.duration_s:g} s of track to the bus{where}", flush=True)
        updates = asyncio.run(_inject(args, swarm, track, name, radius_m))
    print(f"intruder {name}: done after {updates} updates{'' if args.keep else ', withdrawn'}", flush=True)
    return 0
