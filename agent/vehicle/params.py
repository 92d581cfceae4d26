"""Parameter read and write, with old and new names, and both PARAM_VALUE encodings.

Firmware renames parameters (ArduPilot 4.7: SYSID_THISMAV -> MAV_SYSID, the old name then
silently ignored), so a read asks for every candidate name at once and remembers whichever
the vehicle answers to. ArduPilot sends integer parameters as float values (C cast); PX4
puts the integer's bytes in the float (bytewise); AUTOPILOT_VERSION's capability bits say
which, and the autopilot family's default holds until it arrives.
"""

from __future__ import annotations

import asyncio
import math
import struct
from dataclasses import dataclass
from typing import Callable

from agent.vehicle.errors import ParamError
from agent.vehicle.link import MavlinkLink

MAV_PARAM_TYPE_REAL32 = 9
# MAV_PARAM_TYPE -> struct format of the integer held bytewise in the float's 4 bytes
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


@dataclass(frozen=True)
class Param:
    name: str
    value: float
    param_type: int


def decode_value(raw: float, param_type: int, bytewise: bool) -> float:
    """The parameter's value from PARAM_VALUE.param_value."""
    fmt = _INT_FORMATS.get(param_type)
    if not bytewise or fmt is None:
        return float(raw)
    data = struct.pack("<f", raw)
    return float(struct.unpack(fmt, data[: struct.calcsize(fmt)])[0])


def encode_value(value: float, param_type: int, bytewise: bool) -> float:
    """PARAM_SET.param_value for ``value``; integers are rounded and range-checked."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    if not math.isfinite(value):
        raise ParamError(f"integer parameter cannot take {value}")
    integer = int(round(value))
    size = struct.calcsize(fmt)
    try:
        packed = struct.pack(fmt, integer)
    except struct.error:
        raise ParamError(f"{value} does not fit parameter type {param_type}") from None
    if not bytewise:
        return float(integer)
    return struct.unpack("<f", packed + b"\x00" * (4 - size))[0]


def _name(param_id) -> str:
    if isinstance(param_id, (bytes, bytearray)):
        param_id = param_id.decode("ascii", "replace")
    return str(param_id).rstrip("\x00")


class ParamClient:
    """PARAM_REQUEST_READ / PARAM_SET against one target."""

    def __init__(self, link: MavlinkLink, target: Callable[[], tuple[int, int]],
                 candidates: Callable[[str], tuple[str, ...]], bytewise: Callable[[], bool]) -> None:
        self._link = link
        self._target = target
        self._candidates = candidates
        self._bytewise = bytewise
        self._known: dict[str, Param] = {}  # by the name the vehicle uses
        self._waiters: list[tuple[frozenset[str], asyncio.Future]] = []
        link.add_handler("PARAM_VALUE", self._on_value)

    def _on_value(self, msg) -> None:
        sysid, _ = self._target()
        if msg.get_srcSystem() != sysid:
            return
        name = _name(msg.param_id)
        param = Param(name, decode_value(msg.param_value, msg.param_type, self._bytewise()), msg.param_type)
        self._known[name] = param
        for names, fut in self._waiters:
            if name in names and not fut.done():
                fut.set_result(param)

    async def _await_any(self, names: tuple[str, ...], send: Callable[[], None],
                         timeout_s: float, retries: int) -> Param | None:
        fut = asyncio.get_running_loop().create_future()
        entry = (frozenset(names), fut)
        self._waiters.append(entry)
        try:
            for _ in range(max(1, retries)):
                send()
                try:
                    return await asyncio.wait_for(asyncio.shield(fut), timeout_s)
                except asyncio.TimeoutError:
                    continue
            return None
        finally:
            self._waiters.remove(entry)

    async def read(self, name: str, *, timeout_s: float = 1.0, retries: int = 3) -> Param:
        """Read ``name`` (any spelling the autopilot has had, or a concept like "sysid")."""
        names = self._candidates(name)
        sysid, compid = self._target()

        def send() -> None:
            for candidate in names:
                self._link.send(self._link.mav.param_request_read_encode(
                    sysid, compid, candidate.encode("ascii"), -1))

        param = await self._await_any(names, send, timeout_s, retries)
        if param is None:
            raise ParamError(f"vehicle {sysid} has no parameter {' or '.join(names)} (no PARAM_VALUE)")
        return param

    async def write(self, name: str, value: float, *, timeout_s: float = 1.0, retries: int = 3) -> Param:
        """Set ``name`` to ``value`` under whichever name the vehicle has; returns the echo."""
        current = await self.read(name, timeout_s=timeout_s, retries=retries)
        sysid, compid = self._target()
        raw = encode_value(float(value), current.param_type, self._bytewise())

        def send() -> None:
            self._link.send(self._link.mav.param_set_encode(
                sysid, compid, current.name.encode("ascii"), raw, current.param_type))

        for _ in range(max(1, retries)):
            echo = await self._await_any((current.name,), send, timeout_s, 1)
            if echo is not None and _same(echo.value, value, echo.param_type):
                return echo
        raise ParamError(f"vehicle {sysid} did not take {current.name} = {value}")


def _same(got: float, wanted: float, param_type: int) -> bool:
    if param_type in _INT_FORMATS:
        return int(round(got)) == int(round(wanted))
    return math.isclose(got, wanted, rel_tol=1e-6, abs_tol=1e-6)  # float32 round trip
