"""simvehicle: lightweight simulated multirotors speaking MAVLink 2 over UDP.

Each vehicle behaves like ArduCopter 4.7 (default) or PX4 1.16 towards MAVSDK, pymavlink,
MAVProxy and QGroundControl. Run them with the ``simvehicle`` command (``simvehicle.cli``),
or in-process::

    from simvehicle.cli import build_parser, configs_from_args
    from simvehicle.server import Server
    with Server(configs_from_args(build_parser().parse_args(["--count", "3"])), speedup=5) as server:
        server.endpoints()   # [(sysid, host, port), ...]

Layout: ``autopilots/`` (what differs between the firmwares), ``flight`` (modes, arming,
missions), ``fleet`` and ``dynamics`` (physics for all vehicles at once), ``vehicle`` (the
MAVLink endpoint), ``mission_protocol``, ``params``, ``streams``, ``telemetry``,
``setpoints``, ``adsb``, ``clients``, ``signing``, ``server`` (the event loop).
"""

from simvehicle.errors import ConfigError, SimVehicleError

__all__ = ["ConfigError", "SimVehicleError"]
