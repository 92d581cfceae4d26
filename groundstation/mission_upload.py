"""Uploading the formation's mission to a swarm: one offset copy per vehicle, verified.

Each vehicle is a :class:`MissionTarget`: reached over a link of the ground station's own
(:class:`DirectTarget`) or through its agent on the bus (``groundstation.mission_bus``).
For every vehicle, in parallel:

1. connect and learn its sysid (= UAV id, which picks its formation offset) and autopilot;
2. download its current mission as a backup;
3. upload its own copy, download it again and compare item by item.

Nothing is uploaded until every vehicle has answered steps 1-2, so a vehicle that is away
costs nothing. If any upload or comparison fails, every vehicle that changed is given its
backup again (and that is verified too): the swarm either flies the new mission on every
vehicle or keeps the old one. ``all_or_nothing=False`` keeps the vehicles that succeeded.
ArduPilot writes items to storage as they arrive, so restoring the backup is what makes a
failed upload harmless there; PX4 keeps its old mission until an upload completes.
"""

from __future__ import annotations

import asyncio
import enum
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from agent.vehicle.errors import VehicleError
from agent.vehicle.mission import (
    ITEM_TIMEOUT_S, MissionItem, MissionTransferError, Progress, download_flown, verified_upload, wire_items,
)
from groundstation.errors import GroundStationError
from groundstation.missions import Mission, offset_copy
from groundstation.vehicle_link import VehicleLink, VehicleLinkError

CONNECT_TIMEOUT_S = 5.0

Home = tuple[float, float, float] | None
Say = Callable[[str], None]


class Outcome(enum.Enum):
    UPLOADED = "uploaded"  # holds the new mission, verified
    KEPT_OLD = "kept old mission"  # never changed, or given its backup back (verified)
    UNKNOWN = "unknown"  # a restore failed: the vehicle may hold a partial mission


@dataclass
class VehicleResult:
    url: str  # where the vehicle was reached: its URL, or the agent that carries its missions
    sysid: int | None = None
    outcome: Outcome = Outcome.KEPT_OLD
    items: int = 0
    error: str = ""
    transient: bool = False  # its upload broke off and may go through if tried again


@dataclass
class SwarmUploadReport:
    vehicles: list[VehicleResult] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        """0 every vehicle has the new mission; 1 some do not but all kept (or got back) their
        old one; 3 some vehicle's mission is unknown (restore failed)."""
        if any(v.outcome is Outcome.UNKNOWN for v in self.vehicles):
            return 3
        return 0 if all(v.outcome is Outcome.UPLOADED for v in self.vehicles) else 1

    @property
    def worth_retrying(self) -> bool:
        """No vehicle is in doubt, and some upload broke off for want of an answer (not refused,
        not a vehicle that never answered at all)."""
        return self.exit_code == 1 and any(v.transient for v in self.vehicles)


class OffsetError(GroundStationError, ValueError):
    """No formation offset for a vehicle's UAV id."""


class MissionTarget(Protocol):
    """One vehicle whose mission is changed: reached directly (:class:`DirectTarget`) or
    through its agent (``groundstation.mission_bus.AgentTarget``)."""

    label: str
    sysid: int | None  # its UAV id, known once connected

    async def connect(self, timeout_s: float) -> None: ...

    async def download(self) -> tuple[list[MissionItem], Home]:
        """The items it flies and (ArduPilot) its home."""

    async def upload(self, items: list[MissionItem], home: Home, say: Say) -> None:
        """Install ``items`` (home: ArduPilot's slot 0), read back and compared."""

    async def close(self) -> None: ...

    def hint(self) -> str:
        """What to add to the error of a target that did not answer (may be empty)."""


class DirectTarget:
    """A vehicle on a MAVLink link of the ground station's own."""

    def __init__(self, url: str, signing_key: bytes | None, item_timeout_s: float = ITEM_TIMEOUT_S) -> None:
        self.link = VehicleLink(url, signing_key=signing_key)
        self.label = self.link.url
        self.sysid: int | None = None
        self._timeout_s = item_timeout_s

    async def connect(self, timeout_s: float) -> None:
        await self.link.open()
        await self.link.wait_heartbeat(timeout_s)
        self.sysid = self.link.sysid

    async def download(self) -> tuple[list[MissionItem], Home]:
        return await download_flown(self.link, timeout_s=self._timeout_s)

    async def upload(self, items: list[MissionItem], home: Home, say: Say) -> None:
        last_print = [-1]

        def progress(p: Progress) -> None:
            # every quarter of the way, so that eleven vehicles do not flood the terminal
            step = max(1, p.total // 4)
            if p.done == p.total or p.done // step != last_print[0]:
                last_print[0] = p.done // step
                say(f"vehicle {self.sysid}: {p.done}/{p.total} items sent")

        await verified_upload(self.link, wire_items(items, home, self.link.is_ardupilot), on_progress=progress,
                              say=say, timeout_s=self._timeout_s)

    async def close(self) -> None:
        await self.link.close()

    def hint(self) -> str:
        if self.link.peer_signs and not self.link.signing:
            return " (the vehicle signs its frames: give --signing-key)"
        return ""


def direct_targets(urls: list[str], signing_keys: list[bytes | None] | None = None,
                   item_timeout_s: float = ITEM_TIMEOUT_S) -> list[DirectTarget]:
    """The vehicles at ``urls`` over links of the ground station's own; ``signing_keys[k]``
    signs the link to ``urls[k]`` (None: unsigned)."""
    keys = signing_keys or [None] * len(urls)
    return [DirectTarget(url, key, item_timeout_s) for url, key in zip(urls, keys)]


async def upload_targets(
    targets: list[MissionTarget],
    mission: Mission,
    offsets_ned_m: np.ndarray,
    origin,
    say: Say = print,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    all_or_nothing: bool = True,
) -> SwarmUploadReport:
    """Give every target its offset copy of ``mission`` (row ``sysid - 1`` of the offsets)."""
    offsets = np.asarray(offsets_ned_m, dtype=float)
    report = SwarmUploadReport([VehicleResult(t.label) for t in targets])
    try:
        say(f"connecting to {len(targets)} vehicle(s) ...")

        async def prepare(target: MissionTarget, res: VehicleResult):
            await target.connect(connect_timeout_s)
            res.sysid = target.sysid
            backup = await target.download()
            say(f"vehicle {target.sysid} ({target.label}): connected, old mission has {len(backup[0])} item(s)")
            return backup

        prepared = await asyncio.gather(*(prepare(t, r) for t, r in zip(targets, report.vehicles)),
                                        return_exceptions=True)
        failures = [(t, r, p) for t, r, p in zip(targets, report.vehicles, prepared) if isinstance(p, BaseException)]
        for target, res, exc in failures:
            res.error = _describe(exc) + target.hint()  # not worth retrying: --timeout said how long to wait
        sysids = [t.sysid for t in targets]
        if not failures:
            duplicate = {s for s in sysids if sysids.count(s) > 1}
            if duplicate:
                raise OffsetError(f"two vehicles answer with the same sysid {sorted(duplicate)}: give each its own")
            missing = [s for s in sysids if not 1 <= s <= len(offsets)]
            if missing:
                raise OffsetError(f"no formation offset for UAV id(s) {missing}: the formation has "
                                  f"{len(offsets)} offset(s) (UAV id i takes offset i)")
        if failures:
            say(f"nothing uploaded: {len(failures)} vehicle(s) did not answer")
            return report
        backups = list(prepared)
        copies = [list(offset_copy(mission, offsets[t.sysid - 1], origin).items) for t in targets]
        done = [0]

        async def install(target: MissionTarget, res: VehicleResult, items) -> None:
            await target.upload(items, mission.home, say)
            res.outcome, res.items = Outcome.UPLOADED, len(items)
            done[0] += 1
            say(f"vehicle {target.sysid}: verified ({done[0]}/{len(targets)} vehicles done)")

        results = await asyncio.gather(*(install(t, r, c) for t, r, c in zip(targets, report.vehicles, copies)),
                                       return_exceptions=True)
        failed = [r for r, x in zip(report.vehicles, results) if isinstance(x, BaseException)]
        for res, exc in zip(report.vehicles, results):
            if isinstance(exc, BaseException):
                res.error = _describe(exc)
                res.transient = getattr(exc, "transient", False)
                res.outcome = Outcome.UNKNOWN
                say(f"vehicle {res.sysid}: upload failed: {res.error}")
        if failed:
            to_restore = [i for i, r in enumerate(report.vehicles)
                          if r.outcome is Outcome.UNKNOWN or (all_or_nothing and r.outcome is Outcome.UPLOADED)]
            say(f"restoring the old mission on {len(to_restore)} vehicle(s)")

            async def restore(i: int) -> None:
                target, res = targets[i], report.vehicles[i]
                try:
                    await target.upload(*backups[i], lambda text: say(f"(restore) {text}"))
                except (GroundStationError, VehicleError, OSError) as exc:
                    res.outcome = Outcome.UNKNOWN
                    res.error = (res.error + "; " if res.error else "") + f"restore failed: {_describe(exc)}"
                    return
                res.outcome = Outcome.KEPT_OLD

            await asyncio.gather(*(restore(i) for i in to_restore))
        return report
    finally:
        await asyncio.gather(*(t.close() for t in targets), return_exceptions=True)


def _describe(exc: BaseException) -> str:
    if isinstance(exc, (VehicleLinkError, MissionTransferError, GroundStationError, VehicleError)):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"
