"""Uploading the formation's mission to a swarm: one offset copy per vehicle, verified.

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
from typing import Callable

import numpy as np

from groundstation.errors import GroundStationError
from groundstation.mission_protocol import (
    ITEM_TIMEOUT_S, MissionTransferError, Progress, UploadUnconfirmed, differences, download, flown_items,
    upload, wire_items,
)
from groundstation.missions import Mission, offset_copy
from groundstation.vehicle_link import VehicleLink, VehicleLinkError

CONNECT_TIMEOUT_S = 5.0


class Outcome(enum.Enum):
    UPLOADED = "uploaded"  # holds the new mission, verified
    KEPT_OLD = "kept old mission"  # never changed, or given its backup back (verified)
    UNKNOWN = "unknown"  # a restore failed: the vehicle may hold a partial mission


@dataclass
class VehicleResult:
    url: str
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


Say = Callable[[str], None]


async def _verified_upload(link: VehicleLink, wire, say: Say, label: str, timeout_s: float) -> None:
    last_print = [-1]

    def progress(p: Progress) -> None:
        # every quarter of the way, so that eleven vehicles do not flood the terminal
        step = max(1, p.total // 4)
        if p.done == p.total or p.done // step != last_print[0]:
            last_print[0] = p.done // step
            say(f"{label}: {p.done}/{p.total} items sent")

    try:
        await upload(link, wire, progress, timeout_s=timeout_s)
    except UploadUnconfirmed:
        say(f"{label}: no acknowledgement of the last item; reading the mission back to see")
    back = await download(link, timeout_s=timeout_s)
    diff = differences(flown_items(wire, link.is_ardupilot), flown_items(back, link.is_ardupilot))
    if diff:
        raise MissionTransferError(f"{link.url}: read-back differs: " + "; ".join(diff[:3]))


async def upload_swarm(
    urls: list[str],
    mission: Mission,
    offsets_ned_m: np.ndarray,
    origin,
    say: Say = print,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    all_or_nothing: bool = True,
    signing_keys: list[bytes | None] | None = None,
    item_timeout_s: float = ITEM_TIMEOUT_S,
) -> SwarmUploadReport:
    """Give every vehicle its offset copy of ``mission`` (row ``sysid - 1`` of the offsets).

    ``signing_keys[k]`` signs the link to ``urls[k]`` (None: unsigned).
    """
    offsets = np.asarray(offsets_ned_m, dtype=float)
    report = SwarmUploadReport([VehicleResult(url) for url in urls])
    keys = signing_keys or [None] * len(urls)
    links = [VehicleLink(url, signing_key=key) for url, key in zip(urls, keys)]
    try:
        await asyncio.gather(*(link.open() for link in links))
        say(f"connecting to {len(links)} vehicle(s) ...")

        async def prepare(link: VehicleLink, res: VehicleResult):
            await link.wait_heartbeat(connect_timeout_s)
            res.sysid = link.sysid
            backup = await download(link, timeout_s=item_timeout_s)
            say(f"vehicle {link.sysid} ({link.url}): connected, old mission has "
                f"{len(flown_items(backup, link.is_ardupilot))} item(s)")
            return backup

        prepared = await asyncio.gather(*(prepare(l, r) for l, r in zip(links, report.vehicles)),
                                        return_exceptions=True)
        failures = [(l, r, p) for l, r, p in zip(links, report.vehicles, prepared) if isinstance(p, BaseException)]
        for link, res, exc in failures:
            res.error = _describe(exc)  # not worth retrying: --timeout already said how long to wait
            if link.peer_signs and not link.signing:
                res.error += " (the vehicle signs its frames: give --signing-key)"
        sysids = [l.sysid for l in links]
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

        copies = [wire_items(offset_copy(mission, offsets[l.sysid - 1], origin), l.is_ardupilot) for l in links]
        done = [0]

        async def install(link: VehicleLink, res: VehicleResult, wire) -> None:
            await _verified_upload(link, wire, say, f"vehicle {link.sysid}", item_timeout_s)
            res.outcome, res.items = Outcome.UPLOADED, len(flown_items(wire, link.is_ardupilot))
            done[0] += 1
            say(f"vehicle {link.sysid}: verified ({done[0]}/{len(links)} vehicles done)")

        results = await asyncio.gather(*(install(l, r, w) for l, r, w in zip(links, report.vehicles, copies)),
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
                link, res = links[i], report.vehicles[i]
                try:
                    await _verified_upload(link, backups[i], say, f"vehicle {link.sysid} (restore)", item_timeout_s)
                except (GroundStationError, OSError) as exc:
                    res.outcome = Outcome.UNKNOWN
                    res.error = (res.error + "; " if res.error else "") + f"restore failed: {_describe(exc)}"
                    return
                res.outcome = Outcome.KEPT_OLD

            await asyncio.gather(*(restore(i) for i in to_restore))
        return report
    finally:
        await asyncio.gather(*(link.close() for link in links), return_exceptions=True)


def _describe(exc: BaseException) -> str:
    if isinstance(exc, (VehicleLinkError, MissionTransferError)):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"
