"""`groundstation`: one command with subcommands, one module per subcommand.

Each module in COMMANDS exposes ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int`` (the exit code). Heavy imports (zenoh, mavsdk, matplotlib) stay inside
``run`` so that ``groundstation --help`` is instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys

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
    "origin": "groundstation.commands.origin",
    "arm": "groundstation.commands.flight",
    "takeoff": "groundstation.commands.flight",
    "start": "groundstation.commands.flight",
    "land": "groundstation.commands.flight",
    "rtl": "groundstation.commands.flight",
    "hold": "groundstation.commands.flight",
}


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; only the subcommand named in ``argv`` gets its options (None: all do), so
    one command's imports never slow down another's start."""
    parser = argparse.ArgumentParser(prog="groundstation", description=__doc__.splitlines()[0])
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
    argv = sys.argv[1:] if argv is None else argv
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
