"""Regions: which cell of the swarm frame each UAV is in, from its region liveliness token.

An agent holds a token on ``swarm/<s>/region/<cell>/<id>`` (agent.bus.keys) for the cell its
UAV is in, moved as it crosses cells (the new one declared before the old one goes). A
process that hosts agents watches every UAV's token: it changes only at a crossing (a few
times a minute per UAV), so watching all costs next to nothing, while the states, ten a
second per UAV, are then subscribed to only for the UAVs near its own (agent.interest).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import zenoh

from agent.bus import keys

#: (uav_id, cell, present): a token appeared (True) or went (False).
RegionCallback = Callable[[int, tuple[int, int], bool], None]


class RegionWatcher:
    """Calls ``on_change`` (through ``deliver``) for every region token that appears or goes,
    those that exist at declaration included. Keys that are not region tokens are counted."""

    def __init__(self, session: zenoh.Session, swarm: str,
                 deliver: Callable[[Callable[..., None], Any], None], on_change: RegionCallback) -> None:
        self._deliver = deliver
        self._on_change = on_change
        self.bad_keys = 0
        self._sub = session.liveliness().declare_subscriber(
            keys.all_regions(swarm), self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            parsed = keys.parse_key(str(sample.key_expr))
        except keys.BusKeyError:
            parsed = None
        if parsed is None or parsed.topic != "region":
            self.bad_keys += 1
            return
        self._deliver(self._on_change, parsed.uav_id, parsed.cell, sample.kind == zenoh.SampleKind.PUT)

    def undeclare(self) -> None:
        self._sub.undeclare()
