"""`groundstation`: one command with subcommands, one module per subcommand.

Each module in COMMANDS exposes ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int`` (the exit code). Heavy imports (zenoh, mavsdk, matplotlib) stay inside
``run`` so that ``groundstation --help`` is instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from agent.command_line import SIGNING_KEY_ENV, SWARM_ENV, ZENOH_ENV, ArgumentParser
from groundstation.errors import GroundStationError

# subcommand name -> module path
COMMANDS: dict[str, str] = {
    "sim": "groundstation.commands.sim",
    "check": "groundstation.commands.check",
    "up": "groundstation.commands.up",
    "router": "groundstation.commands.router",
    "keys": "groundstation.commands.keys",
    "mission": "groundstation.commands.mission",
    "record": "groundstation.commands.record",
    "plot": "groundstation.commands.plot",
    "formation": "groundstation.commands.formation",
    "topology": "groundstation.commands.topology",
    "gains": "groundstation.commands.gains",
    "avoidance": "groundstation.commands.avoidance",
    "links": "groundstation.commands.links",
    "intruder": "groundstation.commands.intruder",
    "status": "groundstation.commands.status",
    "web": "groundstation.commands.web",
    "origin": "groundstation.commands.origin",
    "arm": "groundstation.commands.flight",
    "takeoff": "groundstation.commands.flight",
    "start": "groundstation.commands.flight",
    "land": "groundstation.commands.flight",
    "rtl": "groundstation.commands.flight",
    "hold": "groundstation.commands.flight",
}


# Options of the bus and vehicle commands that may also come before the command name.
COMMON_OPTIONS: dict[str, tuple[str, str]] = {
    "--zenoh": ("FILE|ENDPOINT", "the swarm's Zenoh router or a Zenoh config file"),
    "--swarm": ("NAME", "swarm name on the bus"),
    "--signing-key": ("FILE|DIR", "MAVLink 2 signing key, or the secrets DIR of `keys init`"),
}


def move_common_options(argv: list[str]) -> list[str]:
    """``--zenoh E status`` -> ``status --zenoh E``. Each command's parser owns its common
    options (their defaults, environment variables and checks), so those typed before the
    command name move behind it (before a ``--``, if any); a command without the option then
    refuses it as usual."""
    head: list[str] = []
    moved: list[str] = []
    i = 0
    while i < len(argv) and argv[i].startswith("-") and argv[i] != "--":
        take = 1 if "=" in argv[i] else 2
        if argv[i].split("=", 1)[0] in COMMON_OPTIONS:
            moved += argv[i:i + take]
            i += take
        else:
            head.append(argv[i])
            i += 1
    rest = argv[i:]
    cut = rest.index("--") if "--" in rest else len(rest)
    return head + rest[:cut] + moved + rest[cut:]


def build_parser(argv: list[str] | None = None) -> ArgumentParser:
    """The parser; only the subcommand named in ``argv`` gets its options (None: all do), so
    one command's imports never slow down another's start."""
    # No abbreviations here: an abbreviated common option would land in this parser, where
    # the command's own default would overwrite it.
    parser = ArgumentParser(prog="groundstation", description=__doc__.splitlines()[0], allow_abbrev=False)
    common = parser.add_argument_group(
        "common options", "accepted before or after the command, by the commands that take them; "
        f"when not given: ${ZENOH_ENV}, ${SWARM_ENV}, ${SIGNING_KEY_ENV}")
    for flag, (metavar, text) in COMMON_OPTIONS.items():
        common.add_argument(flag, metavar=metavar, default=argparse.SUPPRESS, help=text)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = None if argv is None else next((a for a in argv if a in COMMANDS), None)
    for name, module_path in COMMANDS.items():
        module = importlib.import_module(module_path)
        # A module may serve several subcommands (HELP a dict by name, args.command says which).
        text = module.HELP[name] if isinstance(module.HELP, dict) else module.HELP
        cmd_parser = sub.add_parser(name, help=text, description=text)
        if chosen is None or name == chosen:
            module.add_arguments(cmd_parser)
        cmd_parser.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = move_common_options(sys.argv[1:] if argv is None else list(argv))
    args = build_parser(argv).parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except GroundStationError as exc:
        print(f"groundstation {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
