"""What the command lines of ``simvehicle``, ``swarm-agent`` and ``groundstation`` share.

- :class:`ArgumentParser` takes numeric vectors that start with a minus sign as typed:
  ``--home -35.363261,149.165230,584``, ``--from -60,-30,-10``. Plain argparse reads such a
  word as an unknown option ("expected one argument"), since only a plain negative number
  escapes that; the ``=`` form (``--home=-35.36,...``) works with both.
- The common options fall back to environment variables, so that an operator sets them
  once per shell: ``--zenoh`` <- ``SWARM_ZENOH``, ``--swarm`` <- ``SWARM_NAME``,
  ``--signing-key`` <- ``SWARM_SIGNING_KEY``. An option on the line wins; an empty variable
  counts as unset; a bad value in a variable exits 2 with a message naming the variable.

- UAV id lists (``--ids 1-50``, ``1,3,5-9``) are read by :func:`parse_uav_ids`.

No zenoh or MAVLink import happens here unless a variable's value is checked, so every
program's ``--help`` stays quick.
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Callable

from agent.bus.keys import DEFAULT_SWARM, check_name
from agent.errors import AgentError

ZENOH_ENV = "SWARM_ZENOH"
SWARM_ENV = "SWARM_NAME"
SIGNING_KEY_ENV = "SWARM_SIGNING_KEY"

_NUMBER = r"(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
# A comma-separated list of numbers whose first is negative: what argparse mistakes for an option.
_NEGATIVE_VECTOR = re.compile(rf"-{_NUMBER}(?:,[-+]?{_NUMBER})+")


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser, taking negative numeric vectors as values (see above), for options
    and positionals alike (``origin set -35.36,149.16,584``). Subparsers made by
    ``add_subparsers`` are of this class too.

    argparse decides that a word starting with "-" is a value, not an unknown option, by its
    negative-number pattern; this parser's pattern also matches numeric vectors. As with plain
    negative numbers, that holds while no option name itself looks like such a number."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        plain = self._negative_number_matcher.pattern
        self._negative_number_matcher = re.compile(rf"{plain}|^{_NEGATIVE_VECTOR.pattern}$")


class _FromEnvironment(str):
    """A default read from an environment variable, knowing which (for error messages)."""

    variable: str


class _CheckEnvironment:
    """The option's ``type``: checks a value taken from the environment, passes typed ones
    through untouched (the program checks those where it always did)."""

    def __init__(self, check: Callable[[str], object]) -> None:
        self.check = check

    def __call__(self, text: str) -> str:
        if isinstance(text, _FromEnvironment):
            try:
                self.check(str(text))
            except (ValueError, OSError, AgentError) as exc:
                raise argparse.ArgumentTypeError(
                    f"{text.variable}={str(text)!r} in the environment: {exc}") from None
        return str(text)


def environment_default(variable: str, default: str | None) -> str | None:
    """The value of ``variable`` if set and not blank (marked as coming from there), else ``default``."""
    raw = os.environ.get(variable, "").strip()
    if not raw:
        return default
    value = _FromEnvironment(raw)
    value.variable = variable
    return value


def add_env_option(parser, flag: str, *, env: str, default: str | None, help: str,
                   check: Callable[[str], object], **kwargs) -> None:
    """Add ``flag`` taking one string that falls back to environment variable ``env``
    (then to ``default``). ``check(value)`` raises ValueError/OSError/AgentError for a bad
    value of the variable."""
    fallback = f"${env}" if default is None else f"${env}, else {default}"
    parser.add_argument(flag, default=environment_default(env, default), type=_CheckEnvironment(check),
                        help=f"{help} (default {fallback})", **kwargs)


def _check_zenoh(spec: str) -> None:
    from agent.bus import zconfig

    zconfig.client_config(spec)


def _check_swarm(name: str) -> None:
    check_name(name, "swarm name")


def add_zenoh_option(parser, *, default: str | None, help: str) -> None:
    """``--zenoh FILE|ENDPOINT`` (``SWARM_ZENOH``); ``default`` None: no bus unless given."""
    add_env_option(parser, "--zenoh", env=ZENOH_ENV, default=default, check=_check_zenoh,
                   metavar="FILE|ENDPOINT", help=help)


def add_swarm_option(parser, *, help: str = "swarm name on the bus") -> None:
    """``--swarm NAME`` (``SWARM_NAME``)."""
    add_env_option(parser, "--swarm", env=SWARM_ENV, default=DEFAULT_SWARM, check=_check_swarm,
                   metavar="NAME", help=help)


def add_signing_key_option(parser, *, check: Callable[[str], object], help: str,
                           metavar: str = "FILE") -> None:
    """``--signing-key`` (``SWARM_SIGNING_KEY``); ``check`` loads the key as the program will."""
    add_env_option(parser, "--signing-key", env=SIGNING_KEY_ENV, default=None, check=check,
                   metavar=metavar, help=help)


def parse_uav_ids(text: str) -> tuple[int, ...]:
    """UAV ids as typed for ``--ids``: ``1-50``, ``1,3,5-9``; sorted, each once.

    ValueError (argparse shows its message) for anything else: a bad number, a range that
    runs backwards, an id outside MIN_UAV_ID..MAX_UAV_ID, an id given twice."""
    from agent.bus.keys import MAX_UAV_ID, MIN_UAV_ID

    ids: list[int] = []
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        try:
            lo = int(first)
            hi = int(last) if dash else lo
        except ValueError:
            raise ValueError(f"UAV ids {text!r}: expected ids and ranges like 1-50 or 1,3,5-9") from None
        if hi < lo:
            raise ValueError(f"UAV ids {text!r}: the range {part.strip()} runs backwards")
        if not (MIN_UAV_ID <= lo and hi <= MAX_UAV_ID):
            raise ValueError(f"UAV ids {text!r}: ids are {MIN_UAV_ID}..{MAX_UAV_ID} (the vehicles' sysids)")
        ids.extend(range(lo, hi + 1))
    twice = sorted({i for i in ids if ids.count(i) > 1})
    if twice:
        raise ValueError(f"UAV ids {text!r}: {', '.join(map(str, twice))} given twice")
    return tuple(sorted(ids))
