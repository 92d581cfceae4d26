"""swarm-agent: one process per UAV flying the paper's controllers over MAVLink and Zenoh.

    swarm-agent --id I --vehicle URL [--zenoh FILE|ENDPOINT] [--swarm NAME] [--speedup F]
                [--signing-key FILE]

It prints ``swarm-agent I ready on swarm NAME (vehicle URL)`` (flushed) once it is on the bus, and exits 0 on SIGINT/SIGTERM
after putting its vehicle on hold and closing its Zenoh session; bad arguments exit 2 with a
message saying what is wrong.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys

from agent.bus import zconfig
from agent.bus.keys import MAX_UAV_ID, MIN_UAV_ID
from agent.command_line import ArgumentParser, add_signing_key_option
from agent.errors import AgentError
from agent.stop_signals import StopSignals


def _uav_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"UAV id must be an integer, got {text!r}") from None
    if not MIN_UAV_ID <= value <= MAX_UAV_ID:
        raise argparse.ArgumentTypeError(f"UAV id must be {MIN_UAV_ID}..{MAX_UAV_ID} (the vehicle's sysid)")
    return value


def _speedup(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speedup must be a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError("speedup must be a positive number")
    return value


def _signing_key(path: str) -> bytes:
    from agent.vehicle.link import load_signing_key

    return load_signing_key(path)


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(prog="swarm-agent", description=__doc__.splitlines()[0])
    parser.add_argument("--id", type=_uav_id, required=True, metavar="I",
                        help="this UAV's id on the bus: its vehicle's MAVLink sysid")
    parser.add_argument("--vehicle", required=True, metavar="URL",
                        help="the vehicle's MAVLink link: udpout://127.0.0.1:14560, "
                             "udpin://0.0.0.0:14540, tcp://127.0.0.1:5760, serial:///dev/ttyACM0:57600")
    zconfig.add_arguments(parser)
    parser.add_argument("--speedup", type=_speedup, default=1.0, metavar="F",
                        help="simulated seconds per wall second, the same for every process of a run")
    add_signing_key_option(parser, check=_signing_key,
                           help="MAVLink 2 signing key file (32 raw bytes) shared with the vehicle")
    parser.add_argument("--log-level", default="INFO",
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="log verbosity (default INFO)")
    return parser


#: Tests only: shift this process's wall clock by this many seconds, as a host whose clock is
#: off would be (tests/agent/test_clock_skew.py). Every reader of time.time() in the process
#: (the slot grid, the vehicle's receive stamps, the bus's) sees the same skewed clock.
CLOCK_OFFSET_ENV = "SWARM_AGENT_TEST_CLOCK_OFFSET_S"


def _skew_clock() -> None:
    import os
    import time

    text = os.environ.get(CLOCK_OFFSET_ENV)
    if not text:
        return
    try:
        offset_s = float(text)
    except ValueError:
        raise AgentError(f"{CLOCK_OFFSET_ENV}={text!r}: expected seconds") from None
    if not (math.isfinite(offset_s) and abs(offset_s) < 3600.0):
        raise AgentError(f"{CLOCK_OFFSET_ENV}={text!r}: expected seconds within an hour")
    real = time.time
    time.time = lambda: real() + offset_s


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format=f"%(asctime)s agent {args.id} %(levelname)s %(name)s: %(message)s")
    from agent.app import Agent, AgentOptions
    from agent.vehicle.link import load_signing_key
    from agent.vehicle.urls import parse_url

    try:
        _skew_clock()
        parse_url(args.vehicle)
        zconfig.client_config(args.zenoh)  # a bad endpoint or file fails here, clearly
        key = load_signing_key(args.signing_key) if args.signing_key else None
        options = AgentOptions(uav_id=args.id, vehicle_url=args.vehicle, zenoh=args.zenoh,
                               swarm=args.swarm, speedup=args.speedup, signing_key=key)
        agent = Agent(options)
        with StopSignals() as signals:
            return asyncio.run(_run(agent, signals))
    except (AgentError, ValueError) as exc:
        print(f"swarm-agent: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


async def _run(agent, signals: StopSignals) -> int:
    signals.on_stop(asyncio.get_running_loop(), agent.stop)

    async def announce() -> None:
        await agent.ready.wait()
        print(f"swarm-agent {agent.uav_id} ready on swarm {agent.options.swarm} "
              f"(vehicle {agent.options.vehicle_url})", flush=True)

    ready = asyncio.create_task(announce())
    try:
        return await agent.run()
    finally:
        ready.cancel()


if __name__ == "__main__":
    sys.exit(main())
