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


def send_formation(swarm, shape: str, *, spacing_m: float, heading_deg: float = 0.0,
                   alt_m: float | None = None, vehicles: int | None = None, force: bool = False,
                   timeout_s: float):
    """Send formation ``shape`` (a name or a file) to ``swarm`` (a SwarmControl): who runs
    it (an Applied) and what it was, for ``report``. The CLI and the web view's buttons
    (groundstation.web) both come here."""
    from agent.bus import payloads as pl
    from agent.maths import shapes
    from agent.maths.errors import MathsError
    from groundstation.swarm_control import SettingRefused, display_name

    swarm.ensure_origin(timeout_s)  # the offsets are flown in the swarm frame
    n = vehicles or swarm.n_uavs()
    try:
        offsets = shapes.rotate_heading(shapes.resolve_shape(shape, n, spacing_m), heading_deg)
        setting = pl.FormationSetting(
            offsets_ned_m=offsets, shape=display_name(shape), spacing_m=spacing_m,
            heading_deg=heading_deg, alt_m=alt_m)
    except (MathsError, pl.PayloadError) as exc:
        raise SettingRefused(f"formation {shape!r}: {exc}") from None
    applied = swarm.send(setting, force=force, timeout_s=timeout_s)
    alt = f", at {alt_m:g} m" if alt_m is not None else ""
    return applied, (f"{shape} of {n} UAVs, spacing {spacing_m:g} m, "
                     f"heading {heading_deg:g} deg{alt}")


def run(args: argparse.Namespace) -> int:
    from groundstation.swarm_control import report, swarm_control

    with swarm_control(args) as swarm:
        return report(*send_formation(
            swarm, args.shape, spacing_m=args.spacing, heading_deg=args.heading, alt_m=args.alt,
            vehicles=args.vehicles, force=args.force, timeout_s=args.timeout))
