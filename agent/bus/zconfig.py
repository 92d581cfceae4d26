"""The one place Zenoh configs are built.

``--zenoh SPEC``: an ENDPOINT (``tcp/127.0.0.1:7447``) means "client of that router"; anything
else is a path to a full Zenoh JSON5 config FILE, used as written (a secure config from
``groundstation keys init``, a peer mesh, ...). Multicast scouting is off unless the file
itself sets ``scouting.multicast.enabled``: on this kind of machine scouting would otherwise
go out on the real network interface. Shared memory is off unless the file names
``shared_memory`` (see :func:`base_config`).
"""

from __future__ import annotations

import argparse
import json
import os
import re
from collections.abc import Sequence

import zenoh

from agent.errors import AgentError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

# <protocol>/<address>: what Zenoh calls a locator; the protocols Zenoh 1.10 ships with.
_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
_ENDPOINT_RE = re.compile(r"(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^?#\s]+)(?P<rest>[?#]\S*)?")
_HOST_PORT_RE = re.compile(r"(?P<host>\[[0-9A-Fa-f:.]+\]|[^:\[\]]+):(?P<port>\d{1,5})")
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


class ZenohConfigError(AgentError, ValueError):
    """A --zenoh / --listen value that is neither a valid endpoint nor a usable config file."""


def is_endpoint(spec: str) -> bool:
    """True when ``spec`` has the shape of a Zenoh endpoint (``proto/address``), not a path."""
    m = _ENDPOINT_RE.fullmatch(spec)
    return bool(m) and m.group("proto") in _PROTOCOLS


def check_endpoint(endpoint: str) -> str:
    """``endpoint`` if it is a usable Zenoh endpoint; ZenohConfigError saying what is wrong."""
    m = _ENDPOINT_RE.fullmatch(endpoint)
    if not m or m.group("proto") not in _PROTOCOLS:
        raise ZenohConfigError(
            f"{endpoint!r} is not a Zenoh endpoint: expected PROTOCOL/ADDRESS, e.g. "
            f"{DEFAULT_ENDPOINT} (protocols: {', '.join(_PROTOCOLS)})"
        )
    if m.group("proto") in _IP_PROTOCOLS:
        hp = _HOST_PORT_RE.fullmatch(m.group("addr"))
        if not hp or not 0 <= int(hp.group("port")) <= 65535:
            raise ZenohConfigError(f"{endpoint!r}: the address must be HOST:PORT with a port 0..65535")
    return endpoint


def base_config(mode: str) -> dict:
    """What every config of this stack starts from: no multicast scouting (see above), and no
    shared memory. Zenoh 1.10 lazily maps a 16 MiB shared-memory pool per session that sends a
    message over 3 KB, and the router and every subscriber keep it mapped after that session
    is gone: each new session of a bus flood with large payloads left 16 MiB in all of them
    (measured, tests/faults/test_resource_bounds.py). Our payloads are small; TCP is enough."""
    return {"mode": mode, "scouting": {"multicast": {"enabled": False}},
            "transport": {"shared_memory": {"enabled": False}}}


def _from_dict(conf: dict) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(conf))


def client_config(spec: str) -> zenoh.Config:
    """Config of a client of the router at ENDPOINT ``spec``, or the config FILE ``spec``."""
    if not isinstance(spec, str) or not spec.strip():
        raise ZenohConfigError("empty --zenoh value: give a router endpoint such as "
                               f"{DEFAULT_ENDPOINT} or a Zenoh JSON5 config file")
    spec = spec.strip()
    if is_endpoint(spec):
        conf = base_config("client")
        conf["connect"] = {"endpoints": [check_endpoint(spec)]}
        return _from_dict(conf)
    if not os.path.isfile(spec):
        raise ZenohConfigError(
            f"{spec!r} is neither a Zenoh endpoint (e.g. {DEFAULT_ENDPOINT}) nor an existing config file"
        )
    return config_file(spec)


def config_file(path: str) -> zenoh.Config:
    """The Zenoh JSON5 config in ``path``, with multicast scouting off unless it says otherwise."""
    if not os.path.isfile(path):
        raise ZenohConfigError(f"{path}: no such Zenoh config file")
    try:
        conf = zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh raises ZError (or ValueError) with the parser's message
        raise ZenohConfigError(f"{path}: not a valid Zenoh config: {exc}") from None
    # get_json gives JSON text; unset keys read back as null (measured), so this only fills
    # in what the file left out.
    if json.loads(conf.get_json("scouting/multicast/enabled")) is None:
        conf.insert_json5("scouting/multicast/enabled", "false")
    # shared memory reads back as true whether set or not: off unless the file names it
    with open(path, encoding="utf-8", errors="replace") as f:
        if "shared_memory" not in f.read():
            conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


def router_config(listen_endpoints: Sequence[str] = (DEFAULT_ENDPOINT,),
                  connect_endpoints: Sequence[str] = ()) -> zenoh.Config:
    """Config of a router listening on ``listen_endpoints`` and linked to the routers at
    ``connect_endpoints`` (other hosts' routers of one swarm: Zenoh routes between them, and
    a router keeps trying to reach one that is down or cut off)."""
    endpoints = [check_endpoint(e) for e in listen_endpoints]
    if not endpoints:
        raise ZenohConfigError("a router needs at least one --listen endpoint")
    conf = base_config("router")
    conf["listen"] = {"endpoints": endpoints}
    if connect_endpoints:
        conf["connect"] = {"endpoints": [check_endpoint(e) for e in connect_endpoints]}
    return _from_dict(conf)


def router_file(path: str) -> zenoh.Config:
    """A router config from a JSON5 file (e.g. a secure one); its ``mode`` must be router."""
    conf = config_file(path)
    if json.loads(conf.get_json("mode")) != "router":
        raise ZenohConfigError(f"{path}: mode must be \"router\" for a router")
    return conf


def listen_endpoints(conf: zenoh.Config) -> list[str]:
    """The endpoints a config listens on (as configured)."""
    value = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(value, dict):  # per-mode form {router: [...], peer: [...]}
        value = value.get(json.loads(conf.get_json("mode")) or "peer", [])
    return list(value or [])


def peer_config(listen_endpoints: Sequence[str], connect_endpoints: Sequence[str] = ()) -> zenoh.Config:
    """Config of a peer with explicit endpoints (peers left on the default address cannot
    reach each other here). Note: a 1.10 router does not relay between peers."""
    listen = [check_endpoint(e) for e in listen_endpoints]
    if not listen:
        raise ZenohConfigError("a peer needs an explicit listen endpoint")
    conf = base_config("peer")
    conf["listen"] = {"endpoints": listen}
    conf["connect"] = {"endpoints": [check_endpoint(e) for e in connect_endpoints]}
    return _from_dict(conf)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``--zenoh FILE|ENDPOINT`` and ``--swarm NAME`` options every bus program takes
    (with their environment variables, ``agent.command_line``)."""
    from agent.command_line import add_swarm_option, add_zenoh_option

    add_zenoh_option(parser, default=DEFAULT_ENDPOINT,
                     help="router endpoint to connect to as a client, or a Zenoh JSON5 config file")
    add_swarm_option(parser)
