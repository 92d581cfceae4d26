"""swarm-agent: the agents of one or many UAVs flying the paper's controllers over MAVLink and Zenoh.

    swarm-agent --id I --vehicle URL [--zenoh FILE|ENDPOINT] [--swarm NAME] [--speedup F]
                [--signing-key FILE] [--all-states]
    swarm-agent --ids 1-50 --vehicle URL [--vehicle URL ...] ...     (co-hosted: one process)

``--ids`` takes ids and ranges (``1-50``, ``1,3,5-9``) and runs every UAV's agent in this one
process, on one asyncio loop and one Zenoh session (agent.host): each UAV keeps its own bus
identity, and one agent's failure is contained to its UAV. ``--vehicle`` then gives one URL
per UAV in id order (repeated, or comma-separated: what ``groundstation up
--agents-per-process`` passes), or one URL, the first UAV's, the others on the same host at +10
ports each: ``--ids 1-11 --vehicle udpout://127.0.0.1:14560`` flies ``simvehicle --count 11``,
``--ids 1-3 --vehicle tcp://127.0.0.1:5760`` ArduPilot SITL instances 0..2. A
``--signing-key`` path with ``{sysid}`` in it names each vehicle's own key.

The process subscribes to the states of the UAVs its agents need: their topology neighbours
and the UAVs within reach of them, found by region (agent.interest). ``--all-states`` takes
every UAV's instead, as a ground station does (what the agents did before; a comparison).

It prints ``swarm-agent I ready on swarm NAME (vehicle URL)`` (flushed) for each UAV once it is
on the bus with the swarm's current settings, in id order (so the last id's line means all are
ready), and exits 0 on SIGINT/SIGTERM after putting its vehicles on hold and closing its Zenoh
session; 1 if an agent failed (it exits by itself once all have); bad arguments exit 2 with a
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


def _uav_ids(text: str) -> tuple[int, ...]:
    from agent.command_line import parse_uav_ids

    try:
        return parse_uav_ids(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _speedup(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speedup must be a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError("speedup must be a positive number")
    return value


#: In a --signing-key path: replaced by each vehicle's sysid (simvehicle's convention too).
SYSID_FIELD = "{sysid}"


def _signing_key(path: str) -> bytes | None:
    """The key of the path (checked at once), or None for a per-vehicle pattern (checked per UAV)."""
    from agent.vehicle.link import load_signing_key

    return None if SYSID_FIELD in path else load_signing_key(path)


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(prog="swarm-agent", description=__doc__.splitlines()[0])
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--id", type=_uav_id, metavar="I",
                       help="this UAV's id on the bus: its vehicle's MAVLink sysid")
    which.add_argument("--ids", type=_uav_ids, metavar="LIST",
                       help="host these UAVs' agents in this process: 1-50, 1,3,5-9")
    parser.add_argument("--vehicle", required=True, action="append", metavar="URL",
                        help="the vehicle's MAVLink link: udpout://127.0.0.1:14560, "
                             "udpin://0.0.0.0:14540, tcp://127.0.0.1:5760, serial:///dev/ttyACM0:57600; "
                             "with --ids one per UAV (repeated or URL,URL,...) or the first UAV's "
                             "(the others +10 ports each)")
    zconfig.add_arguments(parser)
    parser.add_argument("--speedup", type=_speedup, default=1.0, metavar="F",
                        help="simulated seconds per wall second, the same for every process of a run")
    add_signing_key_option(parser, check=_signing_key,
                           help="MAVLink 2 signing key file (32 raw bytes) shared with the vehicle; "
                                f"a path with {SYSID_FIELD} in it names each vehicle's own key")
    parser.add_argument("--all-states", action="store_true",
                        help="subscribe to every UAV's states, not only the neighbours' and those "
                             "within reach of this process's UAVs")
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
    ids = args.ids or (args.id,)
    # the process's lines that no one UAV's task wrote carry its ids: "7", "1-3", "1,3,5"
    contiguous = ids == tuple(range(ids[0], ids[-1] + 1))
    label = f"{ids[0]}-{ids[-1]}" if contiguous and len(ids) > 1 else ",".join(map(str, ids))
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s agent %(uav)s %(levelname)s %(name)s: %(message)s")
    from agent.log_tags import UavTag

    for handler in logging.getLogger().handlers:
        handler.addFilter(UavTag(label))
    from agent.app import Agent, AgentOptions
    from agent.host import AgentHost
    from agent.vehicle.link import load_signing_key
    from agent.vehicle.urls import vehicle_urls

    try:
        _skew_clock()
        urls = vehicle_urls(args.vehicle, ids)
        zconfig.client_config(args.zenoh)  # a bad endpoint or file fails here, clearly
        agents = []
        for uav_id, url in zip(ids, urls):
            key = None if not args.signing_key else load_signing_key(
                args.signing_key.replace(SYSID_FIELD, str(uav_id)))
            agents.append(Agent(AgentOptions(uav_id=uav_id, vehicle_url=url, zenoh=args.zenoh,
                                             swarm=args.swarm, speedup=args.speedup, signing_key=key,
                                             all_states=args.all_states)))
        host = AgentHost(agents)
        with StopSignals() as signals:
            return asyncio.run(_run(host, signals))
    except (AgentError, ValueError) as exc:
        print(f"swarm-agent: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


async def _run(host, signals: StopSignals) -> int:
    signals.on_stop(asyncio.get_running_loop(), host.stop)

    async def announce() -> None:
        for agent in host.agents:  # in id order: the last one's line says all are ready
            await agent.ready.wait()
            print(f"swarm-agent {agent.uav_id} ready on swarm {agent.options.swarm} "
                  f"(vehicle {agent.options.vehicle_url})", flush=True)

    ready = asyncio.create_task(announce())
    try:
        return await host.run()
    finally:
        ready.cancel()


if __name__ == "__main__":
    sys.exit(main())
