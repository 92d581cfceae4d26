"""Configuration of simulated vehicles: frozen dataclasses and the parsers that build them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from simvehicle.autopilots import FLAVOURS, Flavour
from simvehicle.errors import ConfigError

DEFAULT_HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL's CMAC field
BASE_PORT = 14560
PORT_STRIDE = 10
SPACING_EAST_M = 5.0   # vehicles of one --count stand in a row, this far apart
SYSID_FIELD = "{sysid}"  # in a --signing-key path: replaced by each vehicle's sysid


@dataclass(frozen=True)
class VehicleConfig:
    """One simulated vehicle."""

    instance: int
    sysid: int
    flavour: Flavour
    home: tuple[float, float, float]
    listen: tuple[str, int]
    gcs: tuple[str, int] | None = None
    signing_key: bytes | None = None


def parse_udp_url(url: str, schemes: tuple[str, ...]) -> tuple[str, int]:
    """(host, port) of ``scheme://HOST:PORT``; port 0 means any free port."""
    if "://" not in url:
        raise ConfigError(f"{url!r}: expected {schemes[0]}://HOST:PORT")
    scheme, rest = url.split("://", 1)
    if scheme.lower() not in schemes:
        raise ConfigError(f"{url!r}: scheme must be one of {', '.join(s + '://' for s in schemes)}")
    host, sep, port_text = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host:
        raise ConfigError(f"{url!r}: expected {scheme}://HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(f"{url!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"{url!r}: port {port} out of range")
    return host, port


def parse_home(text: str) -> tuple[float, float, float]:
    """``LAT,LON,ALT`` in degrees and metres AMSL."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ConfigError(f"--home {text!r}: expected LAT,LON,ALT")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(f"--home {text!r}: LAT, LON and ALT must be numbers") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 89.0 or abs(lon) > 180.0:
        raise ConfigError(f"--home {text!r}: latitude within +-89, longitude within +-180")
    return lat, lon, alt


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte MAVLink 2 signing key in a file: 64 hex digits, or 32 raw bytes."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"--signing-key {path}: {exc.strerror}") from None
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ConfigError(f"--signing-key {path}: expected 64 hex digits or 32 raw bytes")


def flavour_named(name: str) -> Flavour:
    try:
        return FLAVOURS[name]
    except KeyError:
        raise ConfigError(f"--autopilot {name!r}: use one of {', '.join(FLAVOURS)}") from None
