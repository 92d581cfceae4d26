"""groundstation: the operator's command line for the swarm."""

from groundstation.errors import GroundStationError

__all__ = ["GroundStationError"]
