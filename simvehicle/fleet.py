"""The physical state of every vehicle of a process, stepped together.

Each vehicle owns one row. Its flight controller writes targets into the row (position to
hold, which axes to hold, velocity and acceleration feed-forward, limits, motors on/off);
:meth:`Fleet.step` runs guidance and dynamics for all rows in one set of numpy operations.
Positions are NED metres about the fleet's reference point ``origin`` (lat, lon, alt AMSL).
"""

from __future__ import annotations

import numpy as np

from agent.maths.geodesy import global_to_ned, ned_to_global
from simvehicle import dynamics


class Fleet:
    """Arrays ``(N, 3)`` and ``(N,)`` over the vehicles, plus the seeded generator for noise."""

    def __init__(self, origin: tuple[float, float, float], capacity: int, seed: int) -> None:
        self.origin = origin
        self.rng = np.random.default_rng(seed)
        n = capacity
        self.count = 0
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))
        self.target = np.zeros((n, 3))
        self.track_xy = np.zeros(n, dtype=bool)
        self.track_z = np.zeros(n, dtype=bool)
        self.vel_ff = np.zeros((n, 3))
        self.acc_ff = np.zeros((n, 3))
        self.powered = np.zeros(n, dtype=bool)
        self.ground = np.zeros(n)
        self.max_xy = np.full(n, 10.0)
        self.max_up = np.full(n, 2.5)
        self.max_down = np.full(n, 1.5)
        self.accel_xy = np.full(n, 2.5)
        self.accel_z = np.full(n, 1.0)
        self.tau = np.full(n, 0.35)
        self.wind_mean = np.zeros((n, 3))
        self.wind_sigma = np.zeros(n)
        self.gust = np.zeros((n, 3))
        self._global: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def add(self, lat_deg: float, lon_deg: float, alt_m: float) -> int:
        """A new row standing on the ground at a global position; returns its index."""
        if self.count >= len(self.pos):
            raise IndexError("fleet is full")
        i = self.count
        self.count += 1
        ned = global_to_ned(lat_deg, lon_deg, alt_m, self.origin)
        self.pos[i] = ned
        self.target[i] = ned
        self.ground[i] = ned[2]
        self._global = None
        return i

    def step(self, dt_s: float) -> None:
        """Advance all vehicles by ``dt_s`` simulated seconds."""
        n = self.count
        if n == 0:
            return
        sl = slice(0, n)
        if not self.powered[sl].any() and not self.vel[sl].any() and np.all(self.pos[sl, 2] >= self.ground[sl]):
            return  # every vehicle stands still on the ground with motors off: nothing moves
        if np.any(self.wind_sigma[sl] > 0.0):
            self.gust[sl] = dynamics.gust_step(self.gust[sl], self.wind_sigma[sl], dt_s,
                                               self.rng.standard_normal((n, 3)))
        vel_sp = dynamics.guidance_velocity(
            self.pos[sl], self.target[sl], self.track_xy[sl], self.track_z[sl], self.vel_ff[sl],
            self.max_xy[sl], self.max_up[sl], self.max_down[sl], self.accel_xy[sl], self.accel_z[sl])
        self.pos[sl], self.vel[sl], self.acc[sl] = dynamics.step(
            self.pos[sl], self.vel[sl], vel_sp, self.acc_ff[sl], self.powered[sl], self.ground[sl],
            self.wind_mean[sl] + self.gust[sl], self.tau[sl], self.accel_xy[sl], self.accel_z[sl], dt_s)
        self._global = None

    def global_position(self, i: int) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of row ``i``; converted for all rows once per step."""
        if self._global is None:
            self._global = ned_to_global(self.pos[: self.count], self.origin)
        lat, lon, alt = self._global
        return float(lat[i]), float(lon[i]), float(alt[i])

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """Fleet-frame NED of a global position."""
        return global_to_ned(lat_deg, lon_deg, alt_m, self.origin)
