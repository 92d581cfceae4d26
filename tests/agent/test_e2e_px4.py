"""End to end on the PX4 path: simvehicle's PX4 flavour, three swarm-agents and a router.

PX4 takes OFFBOARD only once setpoints already stream and leaves it when they stop; the agent
must enter it for formation flight and fly the formation there, then leave it for the
autopilot's own hold.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from agent.bus.payloads import FlightSetting, FormationSetting, GainsSetting, TopologySetting
from agent.maths import metrics
from agent.maths.shapes import paper_v
from tests.agent.swarm_harness import Swarm

pytestmark = pytest.mark.e2e

N = 3
IDS = [1, 2, 3]
SPEEDUP = 2.0
ALT_M = 8.0
OFFSETS = 1.5 * paper_v()[:N]


def test_px4_formation_in_offboard_then_hold():
    swarm = Swarm(N, Path(tempfile.mkdtemp(prefix="agent-e2e-px4-")), speedup=SPEEDUP,
                  autopilot="px4", name="px4")
    try:
        swarm.start()
        swarm.set_origin()
        swarm.publish(TopologySetting(n=N, edges=[(1, 2), (1, 3), (2, 3)], name="complete"))
        swarm.publish(GainsSetting(k1=0.4, k2=0.39, sigma_s=0.5))
        formation = FormationSetting(offsets_ned_m=OFFSETS, shape="v", alt_m=ALT_M)
        swarm.publish(formation)
        swarm.wait_for(lambda st, _: all(i in st and st[i].revisions.get("formation") == formation.revision
                                         for i in IDS), 30, "agents running the formation")
        assert all(swarm.latest[i].autopilot == "px4" for i in IDS)
        swarm.publish(FlightSetting(action="takeoff", alt_m=ALT_M))
        swarm.wait_for(lambda st, _: all(st[i].mode == "hold" and abs(st[i].pos_ned_m[2] + ALT_M) < 0.5
                                         for i in IDS), 90 / SPEEDUP, "takeoff to the altitude")
        assert all(swarm.latest[i].flight_mode != "OFFBOARD" for i in IDS)
        swarm.publish(FlightSetting(action="start"))

        def formed(st, _):
            # and come to rest: UAVs braking from a common drift each stop a little differently
            return (all(st[i].mode == "formation" and st[i].flight_mode == "OFFBOARD"
                        and np.linalg.norm(st[i].vel_ned_mps[:2]) < 0.3 for i in IDS)
                    and metrics.formation_error(swarm.positions(IDS), OFFSETS) < 0.3)

        swarm.wait_for(formed, 180 / SPEEDUP, "the formation flown in OFFBOARD, at rest")
        assert all(abs(swarm.latest[i].pos_ned_m[2] + ALT_M) < 1.0 for i in IDS)  # altitude held
        swarm.publish(FlightSetting(action="hold"))
        swarm.wait_for(lambda st, _: all(st[i].mode == "hold" and st[i].flight_mode == "AUTO.LOITER"
                                         for i in IDS), 30, "PX4 holding in AUTO.LOITER")
        held = swarm.positions(IDS)
        assert metrics.formation_error(held, OFFSETS) < 0.5
        assert np.all(np.isfinite(held))
    finally:
        swarm.stop()
