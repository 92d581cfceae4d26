"""Errors raised by the pure maths on bad input: each is an AgentError and a ValueError."""

from agent.errors import AgentError


class MathsError(AgentError, ValueError):
    """Bad input to a maths function (wrong shape, unknown name, out-of-range parameter)."""


class ShapeError(MathsError):
    """An unknown formation shape, a bad UAV count or a malformed shape file."""


class TopologyError(MathsError):
    """An unknown topology, a malformed adjacency matrix or topology file."""


class ParameterError(MathsError):
    """A controller, vehicle-limit or link parameter out of its valid range."""
