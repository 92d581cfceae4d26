"""The simvehicle package's exception base and its subclasses."""


class SimVehicleError(Exception):
    """Base of all errors raised by simvehicle."""


class ConfigError(SimVehicleError, ValueError):
    """A command-line option, URL, home position or key file is unusable."""
