"""A stand-in for a swarm's agents on a real Zenoh router, for the ground station's tests.

It joins the bus the way agents do (a SwarmBus client holding the presence tokens, taking
every setting it hears into its store, serving that store to late joiners, and reporting the
revisions it runs in its states) and publishes UavStates for the given ids at a fixed rate:
the UAVs hold the formation exactly, and every ``avoid_every`` states UAV 1 reports the
avoidance mode. It applies what it hears without the agents' checks: the ground station's
own check (swarm_control) is what the tests look at.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import zenoh

from agent.bus import zconfig
from agent.bus.payloads import FormationSetting, OriginSetting, UavState
from agent.bus.session import SwarmBus
from agent.bus.settings import SettingsStore
from tests.groundstation.simvehicles import HOME

SWARM = "rectest"
OFFSETS = ((6.0, 0.0), (0.0, 4.0), (0.0, -4.0))
CENTRE_NE = (12.0, -3.0)


def free_endpoint() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Router:
    """An in-process Zenoh router on a free loopback port."""

    def __init__(self) -> None:
        self.endpoint = free_endpoint()
        self._session = zenoh.open(zconfig.router_config([self.endpoint]))

    def close(self) -> None:
        self._session.close()


class SwarmFeed:
    def __init__(self, endpoint: str, ids=(1, 2, 3), rate_hz: float = 20.0, avoid_every: int = 20) -> None:
        self.ids = tuple(ids)
        self.origin = OriginSetting(lat_deg=HOME[0], lon_deg=HOME[1], alt_m=HOME[2])
        self.formation = FormationSetting(offsets_ned_m=OFFSETS, shape="custom")
        self._bus = SwarmBus(endpoint, SWARM).open()
        self.store = SettingsStore([self.origin, self.formation])
        self._bus.serve_settings(self.store)
        self._bus.on_settings(lambda setting, _recv_s: self.store.offer(setting))
        for uav_id in self.ids:
            self._bus.declare_presence(uav_id)
        self._period_s = 1.0 / rate_hz
        self._avoid_every = avoid_every
        self._stop = threading.Event()
        self.published = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seq = 0
        while not self._stop.wait(self._period_s):
            revisions = self.store.revisions()
            for uav_id in self.ids:
                north, east = np.add(CENTRE_NE, OFFSETS[uav_id - 1])
                avoiding = uav_id == 1 and (seq // self._avoid_every) % 2 == 1
                self._bus.publish(UavState(id=uav_id, seq=seq, stamp_s=time.time(),
                                           pos_ned_m=(float(north), float(east), -10.0), vel_ned_mps=(0.0, 0.0, 0.0),
                                           mode="avoid" if avoiding else "formation", armed=True,
                                           autopilot="simvehicle", revisions=revisions))
            seq += 1
            self.published = seq

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._bus.close()
