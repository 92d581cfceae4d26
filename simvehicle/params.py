"""The parameter table of one vehicle and the PARAM_VALUE encodings of the two firmwares."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable

from simvehicle.autopilots.base import (
    PARAM_INT8, PARAM_INT16, PARAM_INT32, PARAM_REAL32, ParamSpec,
)

_INT_RANGES = {PARAM_INT8: (-128, 127), PARAM_INT16: (-32768, 32767),
               PARAM_INT32: (-2147483648, 2147483647)}


def encode_value(value: float, ptype: int, bytewise: bool) -> float:
    """The float carried in PARAM_VALUE.param_value.

    C-cast (ArduPilot): the number itself. Bytewise (PX4): an integer's bytes reinterpreted
    as a float32, so that int32 values survive exactly.
    """
    if ptype == PARAM_REAL32 or not bytewise:
        return float(value)
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def decode_value(wire: float, ptype: int, bytewise: bool) -> float:
    """Inverse of :func:`encode_value` for a PARAM_SET's param_value."""
    if ptype == PARAM_REAL32 or not bytewise:
        return float(wire)
    return float(struct.unpack("<i", struct.pack("<f", wire))[0])


class ParamStore:
    """Names, types and current values in a fixed order (the order PARAM_VALUE indexes)."""

    def __init__(self, specs: Iterable[ParamSpec], overrides: dict[str, float] | None = None):
        self._specs = tuple(specs)
        self._index = {s.name: i for i, s in enumerate(self._specs)}
        self._values = [float(s.default) for s in self._specs]
        self._by_role = {s.role: s for s in self._specs if s.role}
        for name, value in (overrides or {}).items():
            self._values[self._index[name]] = float(value)

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def index_of(self, name: str) -> int | None:
        return self._index.get(name)

    def spec(self, index: int) -> ParamSpec:
        return self._specs[index]

    def value(self, index: int) -> float:
        return self._values[index]

    def get(self, name: str) -> float:
        return self._values[self._index[name]]

    def si(self, role: str, default: float = math.nan) -> float:
        """The value of the parameter playing ``role``, in SI units (``default`` if none does)."""
        spec = self._by_role.get(role)
        if spec is None:
            return default
        return self._values[self._index[spec.name]] * spec.si_per_unit

    def has_role(self, role: str) -> bool:
        return role in self._by_role

    def set(self, name: str, value: float) -> int | None:
        """Set a parameter; returns its index, or None when the name is unknown or the value
        is not a finite number (real firmware ignores both). Integers are rounded and clipped
        to their type's range."""
        index = self._index.get(name)
        if index is None or not math.isfinite(value):
            return None
        ptype = self._specs[index].ptype
        if ptype in _INT_RANGES:
            lo, hi = _INT_RANGES[ptype]
            value = float(min(max(round(value), lo), hi))
        else:
            value = struct.unpack("<f", struct.pack("<f", value))[0] if abs(value) < 3.4e38 else None
            if value is None:
                return None
        self._values[index] = value
        return index
