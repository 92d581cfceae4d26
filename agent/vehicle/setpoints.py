"""Velocity setpoints and the background streamer that keeps re-sending the latest one.

Autopilots drop out of velocity control when setpoints stop (ArduCopter GUIDED holds after
3 s, PX4 leaves OFFBOARD after about 1 s), and PX4 only enters OFFBOARD once setpoints
already stream. The streamer re-sends the latest setpoint at a fixed rate (>= 10 Hz in
vehicle time) between the agent's control steps and sends a new one at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from dataclasses import dataclass
from typing import Callable

log = logging.getLogger(__name__)

ALT_HOLD_GAIN_PER_S = 0.5  # vertical speed per metre of altitude error, when z cannot be sent
ALT_HOLD_MAX_MPS = 1.0


@dataclass(frozen=True)
class VelocitySetpoint:
    """What the agent asks for: NED velocity, optional NED acceleration feed-forward, and
    optional altitude to hold (AMSL metres)."""

    vel_ned_mps: tuple[float, float, float]
    accel_ned_mps2: tuple[float, float, float] | None = None
    alt_m: float | None = None

    def __post_init__(self) -> None:
        for label, vec in (("vel_ned_mps", self.vel_ned_mps), ("accel_ned_mps2", self.accel_ned_mps2)):
            if vec is not None and (len(vec) != 3 or not all(math.isfinite(v) for v in vec)):
                raise ValueError(f"{label} must be three finite numbers, got {vec!r}")
        if self.alt_m is not None and not math.isfinite(self.alt_m):
            raise ValueError(f"alt_m must be finite, got {self.alt_m!r}")


def make_setpoint(vel_ned_mps, accel_ned_mps2=None, alt_m=None) -> VelocitySetpoint:
    """Normalise array-likes into a VelocitySetpoint."""
    vel = tuple(float(v) for v in vel_ned_mps)
    accel = None if accel_ned_mps2 is None else tuple(float(a) for a in accel_ned_mps2)
    return VelocitySetpoint(vel, accel, None if alt_m is None else float(alt_m))


def altitude_hold_vz(vz_mps: float, alt_m: float, target_alt_m: float) -> float:
    """Down velocity that adds a bounded pull toward ``target_alt_m`` (AMSL)."""
    if not math.isfinite(alt_m):
        return vz_mps
    correction = ALT_HOLD_GAIN_PER_S * (alt_m - target_alt_m)  # below target -> negative (up)
    return vz_mps + max(-ALT_HOLD_MAX_MPS, min(ALT_HOLD_MAX_MPS, correction))


class SetpointStreamer:
    """Calls ``send()`` every ``period_s`` wall seconds while running, and at once on ``kick``."""

    def __init__(self, send: Callable[[], None], period_s: float) -> None:
        if period_s <= 0:
            raise ValueError("period_s must be positive")
        self._send = send
        self.period_s = period_s
        self._task: asyncio.Task | None = None
        self._wake = asyncio.Event()
        self.sent = 0
        self.started_at: float | None = None  # loop time of the first send of this run

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    def start(self) -> None:
        if not self.running:
            self.started_at = None
            self._task = asyncio.create_task(self._run(), name="setpoint streamer")

    def streaming_for_s(self) -> float:
        """Wall seconds since this run's first send (0 when not streaming)."""
        if not self.running or self.started_at is None:
            return 0.0
        return asyncio.get_running_loop().time() - self.started_at

    def kick(self) -> None:
        """Send now (a new setpoint) and restart the period."""
        if self.running:
            self._wake.set()

    async def stop(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        # Python 3.11's wait_for swallows a cancel that lands as the wake event fires (a kick
        # from the control loop at the moment a mode change stops the stream): the task then
        # streamed the last velocity forever and stop() never returned, a fly-away. A stopped
        # run is no longer the streamer's task, so it ends at the next turn whatever the cancel did.
        while self._task is asyncio.current_task():
            try:
                self._send()
                self.sent += 1
                if self.started_at is None:
                    self.started_at = loop.time()
            except Exception:  # a failed send must not end the stream the autopilot relies on
                log.exception("setpoint send failed")
            self._wake.clear()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._wake.wait(), self.period_s)
