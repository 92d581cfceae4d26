"""Errors raised by the vehicle side of an agent (all derive from AgentError)."""

from __future__ import annotations

from agent.errors import AgentError


class VehicleError(AgentError):
    """Base of the errors of agent.vehicle."""


class LinkUrlError(VehicleError, ValueError):
    """A vehicle URL that cannot be parsed or names an unsupported scheme."""


class ConnectTimeout(VehicleError, TimeoutError):
    """No HEARTBEAT from a matching autopilot arrived in time."""


class UnsupportedAutopilot(VehicleError):
    """The HEARTBEAT names an autopilot this package has no quirks for."""


class CommandError(VehicleError):
    """A command was refused, or no COMMAND_ACK came back after every retry."""


class CommandRejected(CommandError):
    """The vehicle answered with a COMMAND_ACK result other than ACCEPTED."""

    def __init__(self, command: int, result: int, detail: str = "") -> None:
        self.command = command
        self.result = result
        text = f"command {command} rejected with MAV_RESULT {result}"
        super().__init__(f"{text}: {detail}" if detail else text)


class CommandTimeout(CommandError, TimeoutError):
    """No answer to a command (or no state change confirming it) in time."""


class UnknownMode(VehicleError, ValueError):
    """A flight-mode name the vehicle's autopilot does not have."""


class ParamError(VehicleError):
    """A parameter that the vehicle does not have, or that did not take the value set."""


class VehicleTimeout(VehicleError, TimeoutError):
    """The vehicle's state did not reach what was waited for in time."""
