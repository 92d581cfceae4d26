"""Firmware flavours: what makes the simulated vehicle look like ArduCopter or PX4.

A flavour (:class:`~simvehicle.autopilots.base.Flavour`) holds the HEARTBEAT identity, the
custom-mode encoding, the behaviour behind each mode, the parameter table and the few
timing rules in which the two firmwares differ.
"""

from simvehicle.autopilots.ardupilot import ARDUCOPTER
from simvehicle.autopilots.base import Behaviour, Flavour, Mode
from simvehicle.autopilots.px4 import PX4

FLAVOURS = {"ardupilot": ARDUCOPTER, "px4": PX4}

__all__ = ["ARDUCOPTER", "PX4", "FLAVOURS", "Behaviour", "Flavour", "Mode"]
