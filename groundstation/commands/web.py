"""`groundstation web [--listen HOST:PORT] [--token T] | --replay RUN_DIR`: the swarm in a browser.

Live: a page served by the ground station, updated at 5 Hz from the bus (the swarm frame
from above with slots, links, intruders; altitudes; formation error, C(t) and the
nearest-pair separation over the last minutes; the settings in force; an event log) and
buttons for takeoff, start, hold, land and the formation shape, which go through the CLI's
own code (groundstation.web.server). ``--replay`` plays a recording with a time slider
instead. `groundstation up` starts one (``--no-web`` skips it).
"""

from __future__ import annotations

import argparse

HELP = "a live web view of the swarm (or --replay of a recording), with its buttons"
DEFAULT_LISTEN = "127.0.0.1:8000"
READY = "web view on "  # the ready line's start: `up` waits for it


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.swarm_control import add_swarm_options

    p.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                   help=f"where the page is served (default {DEFAULT_LISTEN}; port 0: any free one)")
    p.add_argument("--token", metavar="T",
                   help="a secret the buttons' commands must carry (open the page with ?token=T); "
                        "needed for buttons when listening beyond loopback")
    p.add_argument("--replay", metavar="RUN_DIR",
                   help="play this recording (a run folder or its recording folder) instead of the bus")
    add_swarm_options(p, force=False, timeout=False)


def parse_listen(text: str) -> tuple[str, int]:
    from groundstation.errors import GroundStationError

    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise GroundStationError(f"--listen {text!r}: expected HOST:PORT, e.g. {DEFAULT_LISTEN}")
    return host, int(port)


def run(args: argparse.Namespace) -> int:
    import asyncio

    from agent.stop_signals import StopSignals
    from groundstation.errors import GroundStationError
    from groundstation.record import RecordingError

    host, port = parse_listen(args.listen)
    if args.token is not None and not args.token:
        raise GroundStationError("--token must not be empty")
    replay = None
    if args.replay:
        from groundstation.web.replay import replay_document

        try:
            replay = replay_document(args.replay)
        except (RecordingError, OSError) as exc:
            raise GroundStationError(f"--replay {args.replay}: {exc}") from None
    with StopSignals() as signals:
        return asyncio.run(_serve(args, host, port, replay, signals))


async def _serve(args, host: str, port: int, replay: dict | None, signals) -> int:
    import asyncio
    import time

    from aiohttp import web

    from agent.bus.session import BusError, SwarmBus
    from agent.bus.zconfig import ZenohConfigError
    from agent.errors import AgentError
    from groundstation.errors import GroundStationError
    from groundstation.web.server import WebServer
    from groundstation.web.view import SwarmView

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    signals.on_stop(loop, stop.set)
    bus = None
    if replay is None:
        try:
            bus = SwarmBus(args.zenoh, args.swarm, loop=loop).open()
        except (BusError, ZenohConfigError, AgentError) as exc:
            raise GroundStationError(f"cannot reach the swarm bus at {args.zenoh}: {exc}") from None
    try:
        if bus is not None:
            view = SwarmView(bus.swarm, await asyncio.to_thread(bus.fetch_settings))
            bus.on_states(view.on_state)
            bus.on_stats(view.on_stats)
            bus.on_settings(view.on_setting)
            bus.on_intruders(view.on_intruder, view.on_intruder_clear)
            bus.watch_presence(lambda i: view.on_join(i, time.time()),
                               lambda i: view.on_leave(i, time.time()))
            server = WebServer(host=host, token=args.token, bus_args=args, frame=view.frame,
                               snapshot=view.snapshot)
        else:
            server = WebServer(host=host, token=None, replay=replay)
        runner = web.AppRunner(server.app(), access_log=None, shutdown_timeout=1.0)
        await runner.setup()
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise GroundStationError(f"--listen {host}:{port}: {exc.strerror or exc}") from None
        bound = runner.addresses[0][1]
        shown = f"[{host}]" if ":" in host else host
        token = f"?token={args.token}" if args.token else ""
        buttons = "buttons on" if server.controls else \
            "buttons off (beyond loopback: give --token)" if replay is None else "replay"
        print(f"{READY}http://{shown}:{bound}/{token} ({buttons})", flush=True)
        ticks = asyncio.create_task(server.run_ticks())
        await stop.wait()
        server.close()
        ticks.cancel()
        await runner.cleanup()
    finally:
        if bus is not None:
            bus.close()
    return signals.exit_code
