"""What the web page shows of a live swarm, kept from the bus: a pure state keeper.

:class:`SwarmView` takes the bus's samples (states, stats, settings, intruder tracks,
presence) as they come and, at each :meth:`SwarmView.frame` call (the server's 5 Hz tick),
makes one JSON-ready frame: every UAV with its slot in the formation (a ghost marker), the
topology's edges coloured by link state, the intruders with their tracks, the swarm figures
(``status_table.swarm_figures``, the same numbers as ``status``), the settings in force and
the events since the previous frame. No I/O and no clock: the caller passes ``now_s``
(``time.time()``, the clock of ``UavState.stamp_s``), so tests feed it by hand.

A link's state is what its two ends counted between their last two stats reports (about a
second): "used" when neighbour states went into control steps, else the most frequent of
"late" (the neighbour's state of the slot not in by the step), "dropped", "stale" and
"out_of_range"; "unknown" before two reports.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from agent.bus import payloads as pl
from groundstation.status_table import swarm_figures

#: seconds of figures the page plots (and a page that opens late gets)
HISTORY_S = 300.0
MAX_EVENTS = 200  # the newest events a page that opens late gets
TRACK_POINTS = 60  # an intruder's last positions, drawn as its track
LINK_OUTCOMES = ("used", "late", "dropped", "stale", "out_of_range")
LOST_LINK = ("late", "dropped", "stale", "out_of_range")


def _finite(x: float) -> float | None:
    return round(float(x), 3) if x is not None and math.isfinite(x) else None


def _vec(v) -> list[float] | None:
    return None if v is None else [round(float(c), 3) for c in v]


@dataclass(frozen=True)
class Event:
    t_s: float
    text: str

    def to_json(self) -> dict:
        return {"t": round(self.t_s, 3), "text": self.text}


def slots(positions: dict[int, tuple[float, ...]], offsets_ned_m) -> dict[int, list[float]]:
    """Where each UAV's slot of the formation is now: its offset about the swarm's current
    centre (the mean of x_i - f_i, the point Definition 1's error is measured about).
    2-D offsets keep each UAV's own altitude."""
    f = np.asarray(offsets_ned_m, dtype=float)
    ids = [i for i in sorted(positions) if i <= len(f)]
    if not ids:
        return {}
    dim = f.shape[1]
    x = np.array([positions[i] for i in ids], dtype=float)
    fi = f[[i - 1 for i in ids]]
    centre = (x[:, :dim] - fi).mean(axis=0)
    out = {}
    for k, i in enumerate(ids):
        slot = x[k].copy()
        slot[:dim] = centre + fi[k]
        out[i] = _vec(slot)
    return out


def link_state(deltas: list[dict[str, int]]) -> str:
    """One edge's state from its ends' counter increments (see the module docstring)."""
    total = {k: sum(d.get(k, 0) for d in deltas) for k in LINK_OUTCOMES}
    if not any(total.values()):
        return "unknown"
    if total["used"] > 0 and total["used"] >= max(total[k] for k in LOST_LINK):
        return "used"
    return max(LOST_LINK, key=lambda k: total[k])


def settings_summary(current: dict[str, pl.Setting]) -> dict[str, dict]:
    """The settings in force as the page lists them (the gains with their spectral radius
    for the topology in force, as `groundstation check` computes it)."""
    out = {}
    for kind, s in sorted(current.items()):
        body = s.body()
        if kind == "topology":
            body = {"name": s.name, "n": s.n, "links": len(s.edges)}
        elif kind == "formation":
            body = {k: body[k] for k in ("shape", "spacing_m", "heading_deg", "alt_m")}
            body["uavs"] = len(s.offsets_ned_m)
        elif kind == "route":
            body = {"waypoints": len(s.waypoints_ned_m), "speed_mps": s.speed_mps}
        out[kind] = {"revision": s.revision, "sender": s.sender, **body}
    gains, topology = current.get("gains"), current.get("topology")
    if gains is not None and topology is not None:
        out["gains"]["spectral_radius"] = _spectral_radius(topology, gains)
    return out


def _spectral_radius(topology: pl.TopologySetting, gains: pl.GainsSetting) -> float | None:
    from agent.maths.errors import MathsError
    from agent.maths.stability import analyse

    w = np.zeros((topology.n, topology.n))
    for a, b in topology.edges:
        w[a - 1, b - 1] = w[b - 1, a - 1] = 1.0
    try:
        return _finite(analyse(w, gains.sigma_s, gains.k1, gains.k2).spectral_radius)
    except MathsError:
        return None


class SwarmView:
    """The live swarm as the page sees it. Feed it with the ``on_*`` methods (from one
    thread or one asyncio loop; the presence ones get the time from the caller, as the bus's
    presence callbacks carry none), read it with :meth:`frame` and :meth:`snapshot`."""

    def __init__(self, swarm: str, current: dict[str, pl.Setting] | None = None) -> None:
        self.swarm = swarm
        self.states: dict[int, pl.UavState] = {}
        self.members: set[int] = set()
        self.current: dict[str, pl.Setting] = dict(current or {})
        self.intruders: dict[str, pl.IntruderTrack] = {}
        self._tracks: dict[str, deque] = {}
        self._counters: dict[tuple[int, int], tuple[dict, dict]] = {}  # (id, peer) -> (previous, newest)
        self._link_states: dict[tuple[int, int], str] = {}
        self._pending: dict[str, pl.Setting] = {}  # settings sent and not yet run by every member
        self.history: deque[list] = deque()
        self.events: deque[Event] = deque(maxlen=MAX_EVENTS)
        self._new_events: list[Event] = []
        self._settings_json = settings_summary(self.current)

    # --- bus samples ---------------------------------------------------------------

    def _event(self, t_s: float, text: str) -> None:
        self._new_events.append(Event(t_s, text))  # into self.events once handed over

    def on_state(self, s: pl.UavState, recv_s: float) -> None:
        old = self.states.get(s.id)
        if old is not None and old.mode != s.mode:
            if s.mode == "avoid":
                self._event(recv_s, f"UAV {s.id} entered avoidance")
            elif old.mode == "avoid":
                self._event(recv_s, f"UAV {s.id} left avoidance ({s.mode})")
            else:
                self._event(recv_s, f"UAV {s.id}: {old.mode} -> {s.mode}")
        self.states[s.id] = s
        for kind, setting in list(self._pending.items()):
            running = [i for i in self.members if self.states.get(i) is not None
                       and self.states[i].revisions.get(kind, -1) >= setting.revision]
            if self.members and len(running) == len(self.members):
                del self._pending[kind]
                self._event(recv_s, f"{kind} running on all {len(running)} UAVs")

    def on_stats(self, s: pl.UavStats, _recv_s: float) -> None:
        for link in s.links:
            newest = {k: getattr(link, k) for k in LINK_OUTCOMES}
            prev = self._counters.get((s.id, link.peer_id), (None, None))[1]
            self._counters[(s.id, link.peer_id)] = (prev, newest)

    def on_setting(self, s: pl.Setting, recv_s: float) -> None:
        held = self.current.get(s.KIND)
        if held is not None and held.revision >= s.revision:
            return  # an old one again (a keeper re-sending it to a late joiner)
        self.current[s.KIND] = s
        self._settings_json = settings_summary(self.current)
        what = f" {s.action}" if isinstance(s, pl.FlightSetting) else \
            f" {s.shape}" if isinstance(s, pl.FormationSetting) else \
            f" {s.name}" if isinstance(s, pl.TopologySetting) else ""
        self._event(recv_s, f"{s.KIND}{what} sent by {s.sender}")
        self._pending[s.KIND] = s

    def on_intruder(self, track: pl.IntruderTrack, recv_s: float) -> None:
        if track.name not in self.intruders:
            self._event(recv_s, f"intruder {track.name} tracked")
        self.intruders[track.name] = track
        self._tracks.setdefault(track.name, deque(maxlen=TRACK_POINTS)).append(_vec(track.pos_ned_m))

    def on_intruder_clear(self, name: str, recv_s: float) -> None:
        if self.intruders.pop(name, None) is not None:
            self._event(recv_s, f"intruder {name} cleared")
        self._tracks.pop(name, None)

    def on_join(self, uav_id: int, recv_s: float) -> None:
        if uav_id not in self.members:
            self.members.add(uav_id)
            self._event(recv_s, f"agent {uav_id} joined")

    def on_leave(self, uav_id: int, recv_s: float) -> None:
        if uav_id in self.members:
            self.members.discard(uav_id)
            self._event(recv_s, f"agent {uav_id} lost")

    # --- what the page gets --------------------------------------------------------

    def _edges(self, now_s: float) -> list[dict]:
        topology = self.current.get("topology")
        if topology is None:
            return []
        out = []
        for a, b in topology.edges:
            deltas = []
            for key in ((a, b), (b, a)):
                prev, newest = self._counters.get(key, (None, None))
                if prev is not None:
                    deltas.append({k: newest[k] - prev[k] for k in LINK_OUTCOMES})
            state = link_state(deltas)
            before = self._link_states.get((a, b))
            if before == "used" and state in LOST_LINK:
                self._event(now_s, f"link {a}-{b} cut ({state.replace('_', ' ')})")
            elif before in LOST_LINK and state == "used":
                self._event(now_s, f"link {a}-{b} back")
            self._link_states[(a, b)] = state
            out.append({"a": a, "b": b, "state": state})
        return out

    def frame(self, now_s: float) -> dict:
        """The page's view now; the figures join the history, the events are handed over once."""
        formation = self.current.get("formation")
        offsets = formation.offsets_ned_m if formation is not None else None
        fig = swarm_figures(self.states, offsets)
        point = [round(now_s, 3), _finite(fig.formation_error_m), _finite(fig.aggregation_m),
                 _finite(fig.min_separation_m)]
        self.history.append(point)
        while self.history and self.history[0][0] < now_s - HISTORY_S:
            self.history.popleft()
        placed = {i: s.pos_ned_m for i, s in self.states.items() if s.pos_ned_m is not None}
        ghost = slots(placed, offsets) if offsets is not None else {}
        avoid = self.current.get("avoidance")
        uavs = [{
            "id": s.id, "pos": _vec(s.pos_ned_m), "vel": _vec(s.vel_ned_mps),
            "cmd_vel": _vec(s.cmd_vel_ned_mps), "slot": ghost.get(s.id), "mode": s.mode,
            "shielded": s.shielded,
            "armed": s.armed, "flight_mode": s.flight_mode, "autopilot": s.autopilot,
            "alt": _finite(s.relative_alt_m) if s.pos_ned_m is None else _finite(-s.pos_ned_m[2]),
            "healthy": s.healthy, "present": s.id in self.members, "neighbours": list(s.neighbours),
            "age_s": _finite(max(0.0, now_s - s.stamp_s)),
        } for s in sorted(self.states.values(), key=lambda s: s.id)]
        edges = self._edges(now_s)
        events, self._new_events = self._new_events, []
        self.events.extend(events)
        return {
            "type": "frame", "t": round(now_s, 3), "swarm": self.swarm, "uavs": uavs,
            "edges": edges,
            "intruders": [{"name": t.name, "pos": _vec(t.pos_ned_m), "vel": _vec(t.vel_ned_mps),
                           "radius": t.radius_m, "track": list(self._tracks.get(t.name, ()))}
                          for t in self.intruders.values()],
            "avoid_radius_m": None if avoid is None else avoid.c_m,
            "figures": {"reporting": fig.reporting, "armed": fig.armed, "avoiding": fig.avoiding,
                        "formation_error_m": point[1], "aggregation_m": point[2],
                        "min_separation_m": point[3]},
            "point": point,
            "settings": self._settings_json,
            "events": [e.to_json() for e in events],
        }

    def snapshot(self) -> dict:
        """What a page that opens now needs before the frames: the history and the events."""
        return {"type": "snapshot", "swarm": self.swarm, "history": list(self.history),
                "events": [e.to_json() for e in self.events]}
