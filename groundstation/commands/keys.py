"""`groundstation keys init DIR --vehicles N`: certificates, passwords, signing keys, Zenoh configs."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "make the certificates, passwords, MAVLink signing keys and Zenoh configs of a secure swarm"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from agent.bus.keys import DEFAULT_SWARM
    from groundstation.keys import DEFAULT_HOSTS, DEFAULT_ROUTER_PORT

    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    init = actions.add_parser("init", help="write a new set of secrets into an empty directory",
                              description="Write a CA, the router's TLS certificate, user/password "
                              "dictionary and access control, one Zenoh client config per agent and "
                              "one for the ground station, and one MAVLink signing key per vehicle.")
    init.add_argument("dir", type=Path, metavar="DIR", help="output directory (new or empty)")
    init.add_argument("--vehicles", type=int, required=True, metavar="N", help="UAV ids 1..N")
    init.add_argument("--swarm", default=DEFAULT_SWARM, metavar="NAME",
                      help=f"swarm name on the bus (default {DEFAULT_SWARM})")
    init.add_argument("--hosts", nargs="+", default=list(DEFAULT_HOSTS), metavar="HOST",
                      help="names and IPs the router certificate is valid for "
                      f"(default: {' '.join(DEFAULT_HOSTS)})")
    init.add_argument("--listen", default=f"127.0.0.1:{DEFAULT_ROUTER_PORT}", metavar="HOST:PORT",
                      help="where the router listens (TLS)")
    init.add_argument("--connect", default=None, metavar="HOST:PORT",
                      help="what clients dial (default: the listen address), e.g. router:7447")
    init.add_argument("--no-mtls", dest="mtls", action="store_false",
                      help="no client certificates: user/password only")
    init.add_argument("--days", type=int, default=365, help="certificate validity in days")
    init.add_argument("--agents-answer-settings", action="store_true",
                      help="let agents answer late joiners' settings queries (a stolen agent "
                      "credential can then hand out forged settings; see docs/security.md)")
    init.add_argument("--config-root", type=Path, default=None, metavar="PATH",
                      help="directory path written into the configs, if DIR is mounted elsewhere")


def run(args: argparse.Namespace) -> int:
    from groundstation.keys import Endpoint, SwarmSecretsSpec, init_secrets

    spec = SwarmSecretsSpec(
        vehicles=args.vehicles, swarm=args.swarm, hosts=tuple(args.hosts),
        listen=Endpoint.parse(args.listen),
        connect=Endpoint.parse(args.connect) if args.connect else None,
        mtls=args.mtls, valid_days=args.days,
        agents_answer_settings=args.agents_answer_settings, config_root=args.config_root)
    layout = init_secrets(args.dir, spec)
    print(f"router config:        {layout.router_config}")
    print(f"ground station config: {layout.groundstation_config}")
    print(f"agent configs:         {layout.agent_config(1)} .. {layout.agent_config(spec.vehicles)}")
    print(f"MAVLink signing keys:  {layout.signing_key(1)} .. {layout.signing_key(spec.vehicles)}")
    print(f"keep {layout.ca_key} offline: it can issue new identities for this swarm")
    return 0
