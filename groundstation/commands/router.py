"""`groundstation router`: a Zenoh router process for a local swarm.

There is no ``zenohd`` on PyPI or in Debian; a Python process opened in router mode is one.
Agents and ground-station commands connect to it as clients (``--zenoh ENDPOINT``); with
``--connect`` it links to other hosts' routers, so that one swarm spans them. It prints
``router ready on ENDPOINT[ ENDPOINT...] (zid ZID)`` (flushed) once it listens, so scripts can
wait for that line, and closes its session cleanly on SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse

HELP = "run a Zenoh router that a local swarm's agents and ground station connect to"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; default tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="another router to link to, e.g. another host's tcp/10.0.0.2:7447 (repeatable): "
             "one swarm over several hosts, each with its router",
    )
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="a Zenoh JSON5 router config (e.g. a secure one) instead of --listen",
    )


def run(args: argparse.Namespace) -> int:
    import zenoh

    from agent.bus import zconfig
    from agent.stop_signals import StopSignals
    from groundstation.errors import GroundStationError

    try:
        if args.config and (args.listen or args.connect):
            raise zconfig.ZenohConfigError("give either --config or --listen/--connect, not both")
        if args.config:
            conf = zconfig.router_file(args.config)
        else:
            endpoints = args.listen or [zconfig.DEFAULT_ENDPOINT]
            for endpoint in endpoints:
                if zconfig.check_endpoint(endpoint).rsplit(":", 1)[-1] == "0":
                    # Zenoh would pick a port but cannot tell us which: the ready line would lie.
                    raise zconfig.ZenohConfigError(f"{endpoint}: give an explicit port, not 0")
            conf = zconfig.router_config(endpoints, args.connect or ())
        endpoints = zconfig.listen_endpoints(conf)
    except zconfig.ZenohConfigError as exc:
        raise GroundStationError(str(exc)) from None

    with StopSignals() as signals:
        try:
            session = zenoh.open(conf)
        except Exception as exc:  # ZError: address in use, bad certificate, ...
            raise GroundStationError(f"cannot start the router on {' '.join(endpoints)}: {exc}") from None
        with session:
            print(f"router ready on {' '.join(endpoints)} (zid {session.zid()})", flush=True)
            signals.wait()
        print("router closed", flush=True)
    return 0


if __name__ == "__main__":  # `python -m groundstation.commands.router`: without loading every command
    import sys

    from groundstation.errors import GroundStationError

    _parser = argparse.ArgumentParser(prog="groundstation router", description=HELP)
    add_arguments(_parser)
    try:
        sys.exit(run(_parser.parse_args()))
    except GroundStationError as _exc:
        print(f"groundstation router: error: {_exc}", file=sys.stderr)
        sys.exit(2)
