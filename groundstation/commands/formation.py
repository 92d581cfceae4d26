"""`groundstation formation set SHAPE|FILE`: the formation every agent flies."""

from __future__ import annotations

import argparse

HELP = "set the formation shape (v, line, circle, grid, wedge, or a .json/.csv file of offsets)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.swarm_control import add_swarm_options

    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    s = sub.add_parser("set", help=HELP)
    s.add_argument("shape", metavar="SHAPE|FILE")
    s.add_argument("--spacing", type=float, default=4.0, metavar="M",
                   help="distance between neighbouring slots in metres (default 4: the paper's V)")
    s.add_argument("--heading", type=float, default=0.0, metavar="DEG",
                   help="direction the shape points, degrees clockwise from north (default 0)")
    s.add_argument("--alt", type=float, default=None, metavar="M",
                   help="altitude above the swarm origin to fly it at (default: keep altitude)")
    s.add_argument("--vehicles", type=int, default=None, metavar="N",
                   help="UAVs in the formation (default: as many as the swarm has)")
    add_swarm_options(s)


def run(args: argparse.Namespace) -> int:
    from agent.bus import payloads as pl
    from agent.maths import shapes
    from agent.maths.errors import MathsError
    from groundstation.swarm_control import SettingRefused, display_name, report, swarm_control

    with swarm_control(args) as swarm:
        swarm.ensure_origin(args.timeout)  # the offsets are flown in the swarm frame
        n = args.vehicles or swarm.n_uavs()
        try:
            offsets = shapes.rotate_heading(shapes.resolve_shape(args.shape, n, args.spacing), args.heading)
            setting = pl.FormationSetting(
                offsets_ned_m=offsets, shape=display_name(args.shape), spacing_m=args.spacing,
                heading_deg=args.heading, alt_m=args.alt)
        except (MathsError, pl.PayloadError) as exc:
            raise SettingRefused(f"formation {args.shape!r}: {exc}") from None
        applied = swarm.send(setting, force=args.force, timeout_s=args.timeout)
        alt = f", at {args.alt:g} m" if args.alt is not None else ""
        return report(applied, f"{args.shape} of {n} UAVs, spacing {args.spacing:g} m, "
                               f"heading {args.heading:g} deg{alt}")
