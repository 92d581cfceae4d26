"""swarm-agent: one process per UAV running the paper's formation and avoidance controllers."""

from agent.errors import AgentError

__all__ = ["AgentError"]
