"""The agents' own step flown in lock step: the reference a distributed swarm is held to.

Every UAV runs :class:`agent.loop.ControlStep`, the object `swarm-agent` runs, on the slot grid
of agent.slots: at t_k each UAV's state of slot k goes into every agent's neighbour table, at
t_k + delta each agent computes its step from them, and from then on its vehicle flies the new
setpoint. The vehicles respond as simvehicle's do (simvehicle.dynamics: first-order velocity
loop, bounded acceleration, drag; no wind), stepped at simvehicle's rate. What is left between
this and a distributed run (real agents, simvehicles, MAVLink, the bus) is what the
distributed system adds: bus and MAVLink latency, scheduling jitter, late states, the
autopilot's telemetry rate. bench/bench_sync_agreement.py and tests/agent/test_e2e_swarm.py
compare the two.

Horizontal (2-D formations at a fixed altitude) only: vertical setpoints are zero.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agent.bus.payloads import IntruderTrack, Setting, UavState
from agent.loop import ControlStep, Obstacle
from agent.maths import metrics
from agent.neighbours import NeighbourTable
from agent.settings import SettingsApplier
from groundstation.errors import GroundStationError
from simvehicle import dynamics
from simvehicle.server import STEP_S

#: simvehicle's defaults (ArduPilot flavour: SIM_VEL_TC, WPNAV_ACCEL, WPNAV_ACCEL_Z).
VEHICLE_TAU_S = 0.35
VEHICLE_ACCEL_XY_MPS2 = 2.5
VEHICLE_ACCEL_Z_MPS2 = 1.0


@dataclass(frozen=True, eq=False)
class AgentsRun:
    """Slot by slot: each UAV's position and velocity at t_k (what its slot-k state says) and
    what its step k did."""

    slots: np.ndarray  # (K+1,) slot numbers
    positions: np.ndarray  # (K+1, N, 3)
    velocities: np.ndarray  # (K+1, N, 3)
    avoid: np.ndarray  # (K+1, N) bool; last row: not stepped
    shielded: np.ndarray  # (K+1, N) bool

    def formation_error(self, offsets: np.ndarray) -> np.ndarray:
        f = np.asarray(offsets, dtype=float)
        return np.array([metrics.formation_error(x[:, :f.shape[1]], f) for x in self.positions])

    def avoided(self) -> set[int]:
        return {int(i) + 1 for i in np.flatnonzero(self.avoid.any(axis=0))}


def fly_agents(settings: Sequence[Setting], x0_ned_m, v0_ned_mps, first_slot: int, slots: int,
               speedup: float, intruders: Sequence[IntruderTrack] = (), seed: int = 0) -> AgentsRun:
    """Fly ``slots`` steps from slot ``first_slot`` with every UAV's agent configured by
    ``settings`` (as the bus would have given them), from positions ``x0_ned_m`` and
    velocities ``v0_ned_mps`` (N, 3) at that slot's instant."""
    x = np.array(x0_ned_m, dtype=float)
    v = np.array(v0_ned_mps, dtype=float)
    n = len(x)
    if x.shape != (n, 3) or v.shape != (n, 3):
        raise GroundStationError(f"start positions and velocities must be (N, 3), got {x.shape}, {v.shape}")
    cfgs = []
    for uav_id in range(1, n + 1):
        applier = SettingsApplier(uav_id)
        for s in sorted(settings, key=lambda s: s.revision):
            if not applier.offer(s):
                raise GroundStationError(f"UAV {uav_id} refuses {s.KIND}: {applier.last_rejection}")
        if not applier.config.can_fly_formation:
            raise GroundStationError("the settings do not make a formation to fly (origin, formation, topology)")
        cfgs.append(applier.config)
    steps = [ControlStep(i + 1, speedup, seed=seed) for i in range(n)]
    tables = [NeighbourTable(i + 1) for i in range(n)]
    grid = steps[0].grid(cfgs[0])
    sigma = cfgs[0].sigma_s
    sub = math.ceil(sigma / STEP_S - 1e-9)
    dt = sigma / sub
    before = round(cfgs[0].step_delay_fraction * sub)  # sub-steps flown on the old setpoint
    obstacles = [Obstacle(np.array(t.pos_ned_m), np.array(t.vel_ned_mps), t.radius_m, t.stamp_s)
                 for t in intruders]
    setpoint = v.copy()
    setpoint[:, 2] = 0.0
    modes = ["formation"] * n
    pos_log = np.empty((slots + 1, n, 3))
    vel_log = np.empty((slots + 1, n, 3))
    avoid = np.zeros((slots + 1, n), dtype=bool)
    shielded = np.zeros((slots + 1, n), dtype=bool)

    def fly(setpoints, count):
        nonlocal x, v
        for _ in range(count):
            x, v, _acc = dynamics.step(x, v, setpoints, np.zeros((n, 3)), np.ones(n, bool),
                                       np.full(n, 1e6), np.zeros((n, 3)), np.full(n, VEHICLE_TAU_S),
                                       np.full(n, VEHICLE_ACCEL_XY_MPS2), np.full(n, VEHICLE_ACCEL_Z_MPS2), dt)

    for step_no in range(slots + 1):
        k = first_slot + step_no
        t_k = grid.start_s(k)
        pos_log[step_no], vel_log[step_no] = x, v
        if step_no == slots:
            break
        for j in range(n):
            state = UavState(id=j + 1, seq=k, stamp_s=t_k, slot=k, pos_ned_m=tuple(x[j]),
                             vel_ned_mps=tuple(v[j]), armed=True, mode=modes[j])
            for i in range(n):
                if i != j:
                    tables[i].offer(j + 1, state)
        fly(setpoint, before)
        new = setpoint.copy()
        for i in range(n):
            out = steps[i].step(cfgs[i], k, grid.compute_s(k), pos_log[step_no, i], vel_log[step_no, i],
                                tables[i], obstacles)
            new[i] = out.vel_ned_mps
            new[i, 2] = 0.0
            modes[i] = "avoid" if out.avoid else "formation"
            avoid[step_no, i], shielded[step_no, i] = out.avoid, out.shielded
        setpoint = new
        fly(setpoint, sub - before)
    return AgentsRun(np.arange(first_slot, first_slot + slots + 1), pos_log, vel_log, avoid, shielded)
