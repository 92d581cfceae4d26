"""Vehicle limits applied to the commanded velocity v(t+1) = v(t) + sigma u(t).

A real multirotor cannot follow an arbitrary velocity step: the change per control period is
capped by the acceleration limit, then the speed by the speed limits. In 3-D (north, east,
down) the horizontal speed, climb and descent rates are capped separately, a geofence
(horizontal radius about the swarm origin) removes the outward velocity of a UAV at or past
the fence, and a minimum altitude (metres above the origin, i.e. -down) removes descent below it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.maths.errors import ParameterError
from agent.maths.vectors import cap_length


@dataclass(frozen=True)
class VehicleLimits:
    max_speed_mps: float
    max_accel_mps2: float
    max_climb_mps: float | None = None
    max_descent_mps: float | None = None
    geofence_radius_m: float | None = None
    min_alt_m: float | None = None

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_accel_mps2", "max_climb_mps", "max_descent_mps",
                     "geofence_radius_m"):
            value = getattr(self, name)
            if value is None and name not in ("max_speed_mps", "max_accel_mps2"):
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ParameterError(f"{name} must be a positive number, got {value!r}")
        if self.min_alt_m is not None and not math.isfinite(self.min_alt_m):
            raise ParameterError(f"min_alt_m must be finite, got {self.min_alt_m!r}")


def clamp_velocity(v, v_cmd, sigma: float, limits: VehicleLimits | None, x=None) -> np.ndarray:
    """The velocity command v_cmd (N, dim) after the limits, given the current velocity v and
    (for the geofence and minimum altitude) the positions x. ``limits=None`` returns v_cmd."""
    v_cmd = np.asarray(v_cmd, dtype=float)
    if limits is None:
        return v_cmd
    v = np.asarray(v, dtype=float)
    out = v + cap_length(v_cmd - v, limits.max_accel_mps2 * sigma)
    dim = out.shape[-1]
    out[..., :2] = cap_length(out[..., :2], limits.max_speed_mps)
    if dim == 3:
        climb = limits.max_climb_mps if limits.max_climb_mps is not None else limits.max_speed_mps
        descent = limits.max_descent_mps if limits.max_descent_mps is not None else limits.max_speed_mps
        out[..., 2] = np.clip(out[..., 2], -climb, descent)
    if x is not None:
        x = np.asarray(x, dtype=float)
        if limits.geofence_radius_m is not None:
            horiz = x[..., :2]
            r = np.sqrt(np.add.reduce(horiz * horiz, axis=-1, keepdims=True))  # np.linalg.norm's sums
            at_fence = r >= limits.geofence_radius_m
            if at_fence.any():  # (the rest subtracts zeros from a UAV inside the fence)
                radial = horiz / np.maximum(r, 1e-300)
                outward = np.add.reduce(out[..., :2] * radial, axis=-1, keepdims=True)
                out[..., :2] -= np.where(at_fence & (outward > 0), outward * radial, 0.0)
        if limits.min_alt_m is not None and dim == 3:
            low = (-x[..., 2] <= limits.min_alt_m) & (out[..., 2] > 0)
            out[..., 2] = np.where(low, 0.0, out[..., 2])
    return out
