"""The agent package's exception base; every error it raises on purpose derives from it."""


class AgentError(Exception):
    """Base of all errors raised by the agent package (maths, bus, vehicle link)."""
