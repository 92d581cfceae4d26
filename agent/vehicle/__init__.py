"""The MAVLink side of an agent: one vehicle (ArduPilot or PX4, real or simvehicle).

    vehicle = await Vehicle.connect("udpout://127.0.0.1:14560", speedup=1.0)
    await vehicle.takeoff(10.0)
    await vehicle.start_velocity_control()
    vehicle.set_velocity_ned((1.0, 0.0, 0.0), alt_m=vehicle.state.alt_m)   # each control step
    pos_ned = swarm_position_ned(vehicle.state, origin)
    await vehicle.land(); await vehicle.close()
"""

from agent.vehicle.adsb import AdsbTrack
from agent.vehicle.errors import (
    CommandError,
    CommandRejected,
    CommandTimeout,
    ConnectTimeout,
    LinkUrlError,
    ParamError,
    UnknownMode,
    UnsupportedAutopilot,
    VehicleError,
    VehicleTimeout,
)
from agent.vehicle.frames import swarm_down_to_alt_m, swarm_position_ned, swarm_velocity_ned
from agent.vehicle.link import LinkStats, MavlinkLink, load_signing_key
from agent.vehicle.state import Home, LandedState, VehicleState
from agent.vehicle.urls import LinkUrl, parse_url
from agent.vehicle.vehicle import Vehicle

__all__ = [
    "AdsbTrack", "CommandError", "CommandRejected", "CommandTimeout", "ConnectTimeout", "Home",
    "LandedState", "LinkStats", "LinkUrl", "LinkUrlError", "MavlinkLink", "ParamError",
    "UnknownMode", "UnsupportedAutopilot", "Vehicle", "VehicleError", "VehicleState",
    "VehicleTimeout", "load_signing_key", "parse_url", "swarm_down_to_alt_m",
    "swarm_position_ned", "swarm_velocity_ned",
]
