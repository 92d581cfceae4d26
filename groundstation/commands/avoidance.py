"""`groundstation avoidance set ...`: the collision-avoidance controller (17) and Algorithm 1."""

from __future__ import annotations

import argparse

HELP = ("set the avoidance parameters (c, c0, a, phi's, hysteresis, sensing range, escape speed) "
        "and the safety shield")

# option -> AvoidanceSetting field
_FIELDS = {
    "c": "c_m", "c0": "c0_m", "accel": "accel_mps2", "hysteresis": "hysteresis_m",
    "sense_radius": "sense_radius_m", "body_radius": "body_radius_m", "sensing_range": "sensing_range_m",
    "escape_speed": "escape_speed_mps", "safety_distance": "safety_distance_m", "shield_lag": "shield_lag_s",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.swarm_control import add_swarm_options

    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    s = sub.add_parser("set", help=HELP + "; unnamed ones keep what the swarm runs")
    s.add_argument("--c", type=float, metavar="M", help="external safe distance c to an obstacle")
    s.add_argument("--c0", type=float, metavar="M", help="internal safe distance c0 between UAVs")
    s.add_argument("--accel", type=float, metavar="MPS2", help="acceleration a the input is scaled to")
    s.add_argument("--phi", metavar="A,P,N", help="phi_a,phi_p,phi_n (sum 1), e.g. 0.6,0.3,0.1")
    s.add_argument("--hysteresis", type=float, metavar="M", help="back to formation at c + this")
    s.add_argument("--sense-radius", type=float, metavar="M", help="how far a UAV sees its neighbours")
    s.add_argument("--body-radius", type=float, metavar="M", help="a UAV's radius (its shadow)")
    s.add_argument("--sensing-range", type=float, metavar="M", help="how far intruders are sensed")
    s.add_argument("--escape-speed", type=float, metavar="MPS",
                   help="the speed a UAV opens its distance from an obstacle at (a_i1)")
    s.add_argument("--shield", choices=("on", "off"),
                   help="the safety shield after Algorithm 1 (on by default); off flies (17) as the "
                        "paper has it")
    s.add_argument("--safety-distance", type=float, metavar="M",
                   help="UAV-UAV centre distance the shield keeps (default: two body radii)")
    s.add_argument("--shield-lag", type=float, metavar="S",
                   help="the vehicles' velocity-loop lag the shield allows for")
    add_swarm_options(s)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from agent.bus import payloads as pl
    from agent.maths.avoidance import AvoidanceParams
    from groundstation.swarm_control import SettingRefused, report, swarm_control

    with swarm_control(args) as swarm:
        current = swarm.current.get("avoidance")
        if current is not None:
            base = current.body()
        else:
            defaults = dataclasses.asdict(AvoidanceParams())
            base = {f.name: defaults[f.name] for f in dataclasses.fields(pl.AvoidanceSetting)
                    if f.name in defaults}
        values = dict(base)
        for option, name in _FIELDS.items():
            if getattr(args, option) is not None:
                values[name] = getattr(args, option)
        if args.shield is not None:
            values["shield"] = args.shield == "on"
        if args.phi is not None:
            try:
                values["phi_a"], values["phi_p"], values["phi_n"] = (float(v) for v in args.phi.split(","))
            except ValueError:
                raise SettingRefused(f"--phi {args.phi!r}: expected A,P,N, e.g. 0.6,0.3,0.1") from None
        try:
            setting = pl.AvoidanceSetting(**values)
        except pl.PayloadError as exc:
            raise SettingRefused(f"avoidance: {exc}") from None
        applied = swarm.send(setting, force=args.force, timeout_s=args.timeout)
        shown = ", ".join(f"{k}={('on' if v else 'off') if isinstance(v, bool) else format(v, 'g')}"
                          for k, v in setting.body().items() if v is not None)
        return report(applied, shown)
