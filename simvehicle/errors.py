"""The simvehicle package's exception base."""


class SimVehicleError(Exception):
    """Base of all errors raised by simvehicle."""
