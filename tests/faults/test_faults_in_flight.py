"""Faults during formation flight of six UAVs (real router, simvehicles and agents).

Each fault is applied to the flying V; afterwards the V must re-form, no two vehicles may
have come within c0 of each other at any time (measured from the vehicles' own position
streams, so also while the bus is down), and every process must be left healthy. Each test
prints its figures (re-form time in simulated seconds, minimum separation).
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from tests.faults.flight import (CUT_ID, IDS, SPEEDUP, assert_healthy, gs, min_separation_since,
                                 wait_formed, wall_s)

pytestmark = pytest.mark.e2e


def test_each_agent_killed_and_restarted_in_turn(swarm):
    t0 = time.time()
    reform_sim_s = []
    for victim in IDS:
        assert swarm.kill_agent(victim, signal.SIGKILL) == -signal.SIGKILL
        killed = time.time()
        swarm.start_agent(victim)
        took = wait_formed(swarm, f"the V with agent {victim} restarted", since_s=killed)
        reform_sim_s.append(took * SPEEDUP)
    print("re-formed after each agent's restart in", ", ".join(f"{s:.1f}" for s in reform_sim_s),
          "simulated s")
    min_separation_since(swarm, t0, "agents killed in turn")
    assert_healthy(swarm)
