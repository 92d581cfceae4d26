"""``simvehicle``: run one or many simulated multirotors on MAVLink 2 / UDP.

At start it prints one line per vehicle (flushed), for example::

    simvehicle ready sysid=1 url=udpout://127.0.0.1:14560 autopilot=ardupilot instance=0

``url`` is what a client passes to connect. SIGTERM or Ctrl-C stop it cleanly.
"""

from __future__ import annotations

import argparse
import sys

from agent.command_line import ArgumentParser, add_signing_key_option
from agent.maths.geodesy import ned_to_global
from agent.stop_signals import StopSignals
from simvehicle.config import (
    BASE_PORT, DEFAULT_HOME, PORT_STRIDE, SPACING_EAST_M, SYSID_FIELD, VehicleConfig, flavour_named,
    load_signing_key, parse_home, parse_udp_url,
)
from simvehicle.errors import ConfigError
from simvehicle.server import Server


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="simvehicle", description=__doc__.split("\n")[0].split(": ", 1)[1])
    which = p.add_mutually_exclusive_group()
    which.add_argument("--instance", type=int, default=0, metavar="I",
                       help="serve instance I: sysid I+1 on udp 127.0.0.1:(14560+10*I)")
    which.add_argument("--count", type=int, metavar="N", help="serve instances 0..N-1 in this process")
    # --listen and --home: given once, for the first vehicle (the others derived from it);
    # given once per vehicle of --count, for each (a launcher that placed every vehicle)
    p.add_argument("--listen", metavar="URL", action="append",
                   help="udp://HOST:PORT of the first vehicle (the others at +10 ports each; port 0: "
                        "any free port); repeated: one per vehicle")
    p.add_argument("--sysid", type=int, metavar="S", help="sysid of the first vehicle (default instance+1)")
    p.add_argument("--home", metavar="LAT,LON,ALT", action="append",
                   help="where the first vehicle stands (default ArduPilot's CMAC); others 5 m east of "
                        "each other; repeated: one per vehicle")
    p.add_argument("--speedup", type=float, default=1.0, metavar="F", help="simulated seconds per wall second")
    p.add_argument("--autopilot", default="ardupilot", choices=("ardupilot", "px4"),
                   help="firmware to behave like")
    p.add_argument("--gcs", metavar="URL", help="udpout://HOST:PORT to stream to as well, as SITL does for 14550")
    add_signing_key_option(p, check=_check_key_path,
                           help="MAVLink 2 signing key (64 hex digits or 32 bytes); unsigned traffic is "
                                f"refused; a path with {SYSID_FIELD} in it names each vehicle's own key")
    p.add_argument("--seed", type=int, default=0, help="seed of wind and sensor noise")
    return p


def configs_from_args(args: argparse.Namespace) -> list[VehicleConfig]:
    """The vehicles the command line asks for; raises ConfigError on bad input."""
    if args.count is not None:
        if not 1 <= args.count <= 1000:
            raise ConfigError(f"--count {args.count}: between 1 and 1000")
        instances = list(range(args.count))
    else:
        if not 0 <= args.instance <= 254:
            raise ConfigError(f"--instance {args.instance}: between 0 and 254")
        instances = [args.instance]
    first, n = instances[0], len(instances)
    sysid0 = args.sysid if args.sysid is not None else first + 1
    if not (1 <= sysid0 and sysid0 + n - 1 <= 255):
        raise ConfigError(f"sysids {sysid0}..{sysid0 + n - 1}: must lie within 1..255")
    listens = _listens(args.listen or [], first, n)
    homes = _homes(args.home or [], n)
    gcs = parse_udp_url(args.gcs, ("udpout", "udp")) if args.gcs else None
    if gcs is not None and gcs[1] == 0:
        raise ConfigError(f"--gcs {args.gcs}: needs a port")
    flavour = flavour_named(args.autopilot)
    return [VehicleConfig(instance=instance, sysid=sysid0 + k, flavour=flavour, home=homes[k],
                          listen=listens[k], gcs=gcs,
                          signing_key=_signing_key(args.signing_key, sysid0 + k))
            for k, instance in enumerate(instances)]


def _per_vehicle(values: list[str], n: int, option: str) -> None:
    if len(values) not in (0, 1, n):
        raise ConfigError(f"{option} given {len(values)} times for {n} vehicles: give it once "
                          f"(the first vehicle's) or once per vehicle")


def _listens(urls: list[str], first: int, n: int) -> list[tuple[str, int]]:
    """Each vehicle's (host, port): as given, or from the first one at +PORT_STRIDE each."""
    _per_vehicle(urls, n, "--listen")
    if len(urls) == n and n > 1:
        return [parse_udp_url(url, ("udp", "udpin")) for url in urls]
    host, port = parse_udp_url(urls[0], ("udp", "udpin")) if urls else (
        "127.0.0.1", BASE_PORT + PORT_STRIDE * first)
    if port != 0 and port + PORT_STRIDE * (n - 1) > 65535:
        raise ConfigError(f"ports from {port} for {n} vehicles exceed 65535")
    return [(host, port + PORT_STRIDE * k if port else 0) for k in range(n)]


def _homes(texts: list[str], n: int) -> list[tuple[float, float, float]]:
    """Each vehicle's home: as given, or a row SPACING_EAST_M apart east of the first."""
    _per_vehicle(texts, n, "--home")
    if len(texts) == n and n > 1:
        return [parse_home(text) for text in texts]
    first = parse_home(texts[0]) if texts else DEFAULT_HOME
    rows = [ned_to_global([0.0, SPACING_EAST_M * k, 0.0], first) for k in range(n)]
    return [(float(lat), float(lon), float(alt)) for lat, lon, alt in rows]


def _signing_key(path: str | None, sysid: int) -> bytes | None:
    if not path:
        return None
    return load_signing_key(path.replace(SYSID_FIELD, str(sysid)))


def _check_key_path(path: str) -> None:
    """The environment's key path: one key, or the first vehicle's of a per-vehicle pattern."""
    if SYSID_FIELD not in path:
        load_signing_key(path)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if not args.speedup > 0.0:
            raise ConfigError(f"--speedup {args.speedup}: must be positive")
        server = Server(configs_from_args(args), speedup=args.speedup, seed=args.seed)
    except ConfigError as exc:
        print(f"simvehicle: error: {exc}", file=sys.stderr)
        return 2
    with StopSignals() as signals:
        for line in server.ready_lines():
            print(line, flush=True)
        try:
            server.run(stopping=lambda: signals.stopping)
        finally:
            server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
