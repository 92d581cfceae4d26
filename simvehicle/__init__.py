"""simvehicle: lightweight simulated multirotors speaking MAVLink 2 over UDP."""

from simvehicle.errors import SimVehicleError

__all__ = ["SimVehicleError"]
