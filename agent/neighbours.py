"""The neighbour table: the latest states other agents published, by slot, with staleness.

Every agent keeps the few newest states of each other UAV it hears on the bus. At a control
step it takes the states of the step's slot (``step_view``'s ``of_slot``; with an added link
delay, of that many slots back) and asks which UAVs are *heard*: their newest state sent no
longer than ``stale_after_periods`` control periods ago. A UAV not heard counts
as a broken link, exactly as if the link model had dropped it, so a frozen or dead agent stops
pulling its neighbours within a few periods instead of being chased forever.

Ages use the sender's ``stamp_s`` (``time.time()``): all processes of a run share one clock
(docs/architecture.md, "Frames, units, time").
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

#: Default staleness bound. One lost sample plus scheduling jitter of both ends must not look
#: like a broken link (2 periods would), three lost samples in a row must (so 3 periods).
STALE_AFTER_PERIODS = 3.0

#: Samples kept per neighbour: enough to serve an added link delay of a few periods.
HISTORY_LEN = 16


class HasStamp(Protocol):
    """What the table needs of a state: its sequence number, send time and slot."""

    @property
    def seq(self) -> int: ...

    @property
    def stamp_s(self) -> float: ...

    @property
    def slot(self) -> int | None: ...


S = TypeVar("S", bound=HasStamp)


@dataclass(frozen=True)
class Fresh(Generic[S]):
    """A neighbour's state as served at one control step, with its age in wall seconds."""

    uav_id: int
    state: S
    age_s: float


class NeighbourTable(Generic[S]):
    """Newest states per UAV id; out-of-order and duplicate samples are ignored."""

    def __init__(self, own_id: int, history_len: int = HISTORY_LEN) -> None:
        self.own_id = own_id
        self._history: dict[int, deque[S]] = {}
        self._history_len = history_len
        self.out_of_order = 0

    def offer(self, uav_id: int, state: S) -> bool:
        """Store ``state`` of ``uav_id``; False (and counted) when not newer than the last one."""
        if uav_id == self.own_id:
            return False
        hist = self._history.get(uav_id)
        if hist is None:
            hist = self._history[uav_id] = deque(maxlen=self._history_len)
        elif hist and state.seq <= hist[-1].seq and state.stamp_s <= hist[-1].stamp_s:
            # A restarted agent begins at seq 0 again but with a newer stamp: accept that.
            self.out_of_order += 1
            return False
        hist.append(state)
        return True

    def forget(self, uav_id: int) -> None:
        """Drop what is known of ``uav_id``: its states are no longer received (it is out of
        this UAV's interest), so it must not stay on as a silent UAV where it was last heard."""
        self._history.pop(uav_id, None)

    def known_ids(self) -> list[int]:
        return sorted(self._history)

    def newest(self, uav_id: int) -> S | None:
        hist = self._history.get(uav_id)
        return hist[-1] if hist else None

    def step_view(self, slot: int, now_s: float, max_age_s: float
                  ) -> tuple[dict[int, Fresh[S]], dict[int, S], dict[int, S]]:
        """What a control step asks for, in one pass over the table, by id: ``of_slot``, each
        UAV's state of slot ``slot`` (agent.slots) if it has come in, with its age; ``heard``,
        the newest state of each UAV sent within ``max_age_s`` of ``now_s``; ``silent``, the
        newest of each heard from before but not within ``max_age_s`` (its agent died, froze
        or was cut off). One pass: a step of a large swarm made three, and an object per UAV."""
        of_slot: dict[int, Fresh[S]] = {}
        heard: dict[int, S] = {}
        silent: dict[int, S] = {}
        for uav_id, hist in sorted(self._history.items()):
            if not hist:
                continue
            newest = hist[-1]
            (heard if now_s - newest.stamp_s <= max_age_s else silent)[uav_id] = newest
            for state in reversed(hist):
                if state.slot == slot:
                    of_slot[uav_id] = Fresh(uav_id, state, max(0.0, now_s - state.stamp_s))
                    break
                if state.slot is not None and state.slot < slot:
                    break
        return of_slot, heard, silent
