"""Subcommands of `groundstation`, one module each (see groundstation.cli.COMMANDS)."""
