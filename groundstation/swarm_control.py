"""The ground station's side of the settings on the bus: check, send, and see them applied.

Settings live in the swarm (every agent answers a queryable with the settings it runs), so a
ground-station command is short-lived: it asks the swarm what it runs, checks the new setting
together with that exactly as the agents will (``agent.settings.SettingsApplier``, one code
path for both), publishes it, and waits until every present agent reports the new revision in
its ``UavState.revisions``. A setting that an agent would refuse is refused here first, and
nothing is sent, unless ``force``.

The swarm origin (docs/architecture.md, "The swarm origin"): a command that needs one calls
:meth:`SwarmControl.ensure_origin`, which, when the swarm runs none, sends an ``origin``
setting taken from the lowest-id UAV's home (else its global position) and waits for every
agent to run it. As an ordinary setting it is then the same for every agent, served to late
joiners, and never changes by itself under a flying swarm.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from agent.bus import payloads as pl
from agent.bus.session import BusError, SwarmBus
from agent.bus.zconfig import DEFAULT_ENDPOINT, ZenohConfigError
from agent.command_line import add_swarm_option, add_zenoh_option
from agent.errors import AgentError
from agent.settings import SettingsApplier
from groundstation.errors import GroundStationError

ACK_TIMEOUT_S = 15.0
JOIN_WAIT_S = 10.0  # only an empty swarm waits this long; a loaded machine needed over 3 s
STATE_WAIT_S = 5.0  # every member publishes a state each control period: seconds are plenty
AIRBORNE_M = 1.0  # above home: flying, as the agent judges it (agent.app.Agent._airborne)


class SettingRefused(GroundStationError, ValueError):
    """A setting the swarm would not run (or that cannot be built), with the reason."""


class NoSwarm(GroundStationError):
    """Nobody on the bus to run (or keep) a setting."""


def add_swarm_options(p: argparse.ArgumentParser, *, force: bool = True, timeout: bool = True) -> None:
    """--zenoh, --swarm, --timeout, and --force for commands that send settings."""
    add_zenoh_option(p, default=DEFAULT_ENDPOINT,
                     help="the swarm's Zenoh router or a Zenoh config file")
    add_swarm_option(p)
    if timeout:
        p.add_argument("--timeout", type=float, default=ACK_TIMEOUT_S, metavar="S",
                       help=f"seconds to wait for every agent to apply it (default {ACK_TIMEOUT_S:g})")
    if force:
        p.add_argument("--force", action="store_true",
                       help="send a setting even though the agents would refuse it or it is unstable")


def flying(state: pl.UavState) -> bool:
    """Armed and off the ground, from its state (armed at an unknown height counts as flying:
    the safe side for what is refused while a swarm flies)."""
    return state.armed and (state.relative_alt_m is None or state.relative_alt_m > AIRBORNE_M)


@dataclass(frozen=True)
class OriginPick:
    """Where an origin taken from a UAV comes from."""

    uav_id: int
    source: str  # "home" or "position"
    point: pl.GeoPoint

    def setting(self) -> pl.OriginSetting:
        return pl.OriginSetting(lat_deg=self.point.lat_deg, lon_deg=self.point.lon_deg,
                                alt_m=self.point.alt_amsl_m)

    def describe(self) -> str:
        p = self.point
        return f"UAV {self.uav_id}'s {self.source} {p.lat_deg:.7f},{p.lon_deg:.7f},{p.alt_amsl_m:.1f}"


def origin_from(states: dict[int, pl.UavState], uav_id: int | None = None) -> OriginPick | None:
    """The origin to take from UAV ``uav_id`` (None: the lowest-id UAV with a home, else the
    lowest-id one with a global position): its home, else its global position."""
    ids = sorted(states) if uav_id is None else [uav_id] if uav_id in states else []
    for source in ("home", "global_position"):
        for i in ids:
            point = getattr(states[i], source)
            if point is not None:
                return OriginPick(i, "home" if source == "home" else "position", point)
    return None


@dataclass(frozen=True)
class Applied:
    """Who runs a setting after it was sent."""

    setting: pl.Setting
    members: frozenset[int]
    applied: frozenset[int]

    @property
    def missing(self) -> frozenset[int]:
        return self.members - self.applied

    @property
    def exit_code(self) -> int:
        return 0 if not self.missing else 1


class SwarmControl:
    """One command's view of a running swarm: its members, their states and settings."""

    def __init__(self, bus: SwarmBus) -> None:
        self.bus = bus
        self._newest = bus.newest_states()
        # A fresh session's first liveliness answer can still miss existing tokens (measured
        # on zenoh 1.10): give the watcher's history a moment to arrive before concluding.
        watcher = bus.watch_presence()
        watcher.wait_for(bool, JOIN_WAIT_S)
        self.members = bus.present_ids() | watcher.members()
        self.current = bus.fetch_settings()

    @property
    def states(self) -> dict[int, pl.UavState]:
        """Each UAV's newest state (a copy), decoded now: a command that waits for the swarm
        reads them as they come, one that watches reads them when it shows them."""
        return self._newest.read()

    def wait_until(self, predicate, timeout_s: float) -> bool:
        """Wait (up to ``timeout_s``) until ``predicate(states)`` holds for the newest states
        (read again as they arrive); False on timeout."""
        return self._newest.wait_for(predicate, timeout_s)

    def wait_states(self, timeout_s: float) -> None:
        """Wait (up to ``timeout_s``) until every member has published a state."""
        self.wait_until(lambda states: self.members <= set(states), timeout_s)

    def require_members(self) -> None:
        if not self.members:
            raise NoSwarm(f"no agent is on swarm {self.bus.swarm!r}: nothing would run or keep "
                          "the setting (start the swarm first, e.g. `groundstation up`)")

    def n_uavs(self) -> int:
        """How many UAVs the swarm is made of: its formation, else its highest member id."""
        formation = self.current.get("formation")
        if formation is not None:
            return len(formation.offsets_ned_m)
        self.require_members()
        return max(self.members)

    def refusal(self, setting: pl.Setting) -> str | None:
        """Why the agents would refuse ``setting`` on top of what they run, or None."""
        for uav_id in sorted(self.members) or [1]:
            applier = SettingsApplier(uav_id)
            for running in sorted(self.current.values(), key=lambda s: s.revision):
                applier.offer(running)
            if not applier.offer(setting):
                return f"UAV {uav_id} would refuse it: {applier.last_rejection.split(': ', 1)[-1]}"
        return None

    def send(self, setting: pl.Setting, *, force: bool = False, timeout_s: float = ACK_TIMEOUT_S) -> Applied:
        """Check ``setting``, publish it, and wait (up to ``timeout_s``) for every member to run it."""
        self.require_members()
        reason = self.refusal(setting)
        if reason is not None and not force:
            raise SettingRefused(f"{setting.KIND} refused, nothing sent: {reason} (--force sends it anyway)")
        self.bus.publish(setting)
        return self.wait_applied(setting, timeout_s)

    def flying_ids(self) -> list[int]:
        """Members that fly now (their newest state says armed and airborne)."""
        return sorted(i for i, s in self.states.items() if i in self.members and flying(s))

    def ensure_origin(self, timeout_s: float = ACK_TIMEOUT_S) -> pl.OriginSetting:
        """The swarm's origin; when it runs none, agree one now (the lowest-id UAV's home,
        else its position), sent and run by every member, or GroundStationError."""
        current = self.current.get("origin")
        if current is not None:
            return current
        self.require_members()
        self.wait_states(STATE_WAIT_S)
        pick = origin_from({i: s for i, s in self.states.items() if i in self.members})
        if pick is None:
            raise NoSwarm("the swarm has no origin, and no UAV reports a position to take one from "
                          "(waiting for a GPS fix?); set one: `groundstation origin set LAT,LON,ALT`")
        applied = self.send(pick.setting(), timeout_s=timeout_s)
        report(applied, f"none was set; took {pick.describe()} m AMSL")
        if applied.missing:
            raise GroundStationError("the origin is not run by every UAV: nothing else sent")
        self.current["origin"] = applied.setting
        return applied.setting

    def wait_applied(self, setting: pl.Setting, timeout_s: float) -> Applied:
        applied: frozenset[int] = frozenset()

        def all_run(states: dict[int, pl.UavState]) -> bool:
            nonlocal applied
            applied = frozenset(i for i, s in states.items()
                                if s.revisions.get(setting.KIND, -1) >= setting.revision)
            return self.members <= applied

        self._newest.wait_for(all_run, timeout_s)
        return Applied(setting, self.members, applied & self.members)


@contextlib.contextmanager
def swarm_control(args: argparse.Namespace) -> Iterator[SwarmControl]:
    """Open the bus named by ``args.zenoh``/``args.swarm`` and look at the swarm."""
    try:
        bus = SwarmBus(args.zenoh, args.swarm)
        bus.open()
    except (BusError, ZenohConfigError, AgentError) as exc:
        raise GroundStationError(f"cannot reach the swarm bus at {args.zenoh}: {exc}") from None
    try:
        yield SwarmControl(bus)
    finally:
        bus.close()


def display_name(name_or_path: str) -> str:
    """What a setting made from a name or a file is called on the bus (a file by its stem)."""
    if name_or_path.lower().endswith((".json", ".csv")):
        return Path(name_or_path).stem[:64] or "custom"
    return name_or_path


def describe(applied: Applied, what: str) -> list[str]:
    """What the swarm now runs, as the lines ``report`` prints (the web view shows them too)."""
    n, total = len(applied.applied), len(applied.members)
    lines = [f"{applied.setting.KIND}: {what}; running on {n}/{total} UAVs"]
    if applied.missing:
        lines.append(f"{applied.setting.KIND}: not (yet) applied by UAV(s) "
                     f"{', '.join(map(str, sorted(applied.missing)))}")
    return lines


def report(applied: Applied, what: str) -> int:
    """Print what the swarm now runs; the exit code (1 when some agent did not apply it)."""
    for line in describe(applied, what):
        print(line, flush=True)
    return applied.exit_code
