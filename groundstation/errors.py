"""The groundstation package's exception base."""


class GroundStationError(Exception):
    """Base of all errors raised by the ground station; the CLI prints them and exits 2."""
