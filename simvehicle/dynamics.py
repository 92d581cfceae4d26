"""Multirotor point-mass dynamics for a whole fleet at once (pure numpy, no I/O).

The paper's double integrator (1), p' = v, v' = u, with the inner loop of a multirotor: the
commanded acceleration is a feed-forward term plus a first-order lag towards the velocity
setpoint, limited horizontally and vertically. Arrays are ``(N, 3)`` NED (north, east, down)
or ``(N,)`` per vehicle. A position controller (:func:`guidance_velocity`) turns position
targets into velocity setpoints shaped so that the vehicle can still stop at the target.
"""

from __future__ import annotations

import numpy as np

GRAVITY_MPS2 = 9.80665
# Air drag on the body couples the vehicle to the wind (1/s): in a steady wind the velocity
# loop is left with an offset of about DRAG * tau / (1 + DRAG * tau) of the wind speed.
DRAG_PER_S = 0.15
POSITION_GAIN_PER_S = 1.0


def _clamp_norm_xy(vec: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Scale the (north, east) part of each row down to at most ``limit``."""
    norm = np.hypot(vec[:, 0], vec[:, 1])
    out = vec.copy()
    out[:, :2] *= np.minimum(1.0, limit / np.maximum(norm, 1e-9))[:, None]
    return out


def _bounded(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    # np.clip costs several times a minimum and a maximum on small arrays.
    return np.maximum(np.minimum(x, hi), lo)


def clamp_velocity(vel_ned_mps, max_xy_mps, max_up_mps, max_down_mps) -> np.ndarray:
    """Velocity setpoints limited to the horizontal speed and the climb and descent rates."""
    out = _clamp_norm_xy(np.asarray(vel_ned_mps, dtype=float), np.asarray(max_xy_mps))
    out[:, 2] = _bounded(out[:, 2], -np.asarray(max_up_mps), np.asarray(max_down_mps))
    return out


def _approach_speed(dist_m, max_mps, accel_mps2):
    # A speed from which the vehicle can still brake to a stop at the target: braking at
    # half its acceleration limit leaves room for the velocity loop's lag. Linear close in,
    # so the approach ends without chattering.
    return np.minimum(np.minimum(max_mps, POSITION_GAIN_PER_S * dist_m),
                      np.sqrt(accel_mps2 * dist_m))


def guidance_velocity(pos_ned_m, target_ned_m, track_xy, track_z, vel_ff_ned_mps,
                      max_xy_mps, max_up_mps, max_down_mps, accel_xy_mps2, accel_z_mps2):
    """Velocity setpoints: towards the target on the tracked axes, plus the feed-forward.

    ``track_xy`` and ``track_z`` are ``(N,)`` booleans: whether the horizontal position and
    the altitude are held to the target; untracked axes follow ``vel_ff_ned_mps`` alone.
    """
    err = np.asarray(target_ned_m) - np.asarray(pos_ned_m)
    dist_xy = np.hypot(err[:, 0], err[:, 1])
    speed_xy = _approach_speed(dist_xy, max_xy_mps, accel_xy_mps2) * track_xy
    vel = np.array(vel_ff_ned_mps, dtype=float)
    vel[:, :2] += err[:, :2] * (speed_xy / np.maximum(dist_xy, 1e-9))[:, None]
    err_z = err[:, 2]
    climbing = err_z < 0.0
    limit_z = max_up_mps * climbing + max_down_mps * ~climbing
    vel[:, 2] += _approach_speed(np.abs(err_z), limit_z, accel_z_mps2) * np.sign(err_z) * track_z
    return clamp_velocity(vel, max_xy_mps, max_up_mps, max_down_mps)


def step(pos_ned_m, vel_ned_mps, vel_sp_ned_mps, acc_ff_ned_mps2, powered, ground_down_m,
         wind_ned_mps, tau_s, accel_xy_mps2, accel_z_mps2, dt_s):
    """Advance every vehicle by ``dt_s``; returns (position, velocity, acceleration).

    Powered vehicles track their velocity setpoints; unpowered ones fall. Nothing goes
    below its ground level (``ground_down_m``, the down coordinate of the ground); a vehicle
    on the ground that is not climbing stands still.
    """
    pos = np.asarray(pos_ned_m, dtype=float)
    vel = np.asarray(vel_ned_mps, dtype=float)
    powered = np.asarray(powered, dtype=bool)
    tau = np.maximum(np.asarray(tau_s, dtype=float), 1e-3)[:, None]
    acc = np.asarray(acc_ff_ned_mps2, dtype=float) + (np.asarray(vel_sp_ned_mps) - vel) / tau
    acc = _clamp_norm_xy(acc, np.asarray(accel_xy_mps2))
    acc_z = np.asarray(accel_z_mps2)
    acc[:, 2] = _bounded(acc[:, 2], -acc_z, acc_z)
    # Air drag on the airspeed; the autopilot feeds forward the drag it expects at its own
    # setpoint in still air, so only the wind leaves an offset.
    acc += DRAG_PER_S * (np.asarray(wind_ned_mps) + np.asarray(vel_sp_ned_mps) - vel)
    if not powered.all():
        acc[~powered] = (0.0, 0.0, GRAVITY_MPS2)  # motors off: it falls
    new_vel = vel + acc * dt_s
    new_pos = pos + new_vel * dt_s
    ground = np.asarray(ground_down_m, dtype=float)
    settled = (new_pos[:, 2] >= ground) & ((new_vel[:, 2] >= 0.0) | ~powered)
    np.minimum(new_pos[:, 2], ground, out=new_pos[:, 2])
    if settled.any():
        new_vel[settled] = 0.0
        acc[settled] = 0.0
    return new_pos, new_vel, acc


def gust_step(gust_ned_mps, sigma_mps, dt_s, normal_draws, time_constant_s=5.0):
    """One Ornstein-Uhlenbeck step of the turbulence around the mean wind.

    ``normal_draws`` are standard normal numbers shaped like ``gust_ned_mps`` (the caller
    owns the seeded generator, so this stays pure). Stationary standard deviation: sigma.
    """
    a = np.exp(-dt_s / time_constant_s)
    return a * np.asarray(gust_ned_mps) + np.asarray(sigma_mps)[:, None] * np.sqrt(1.0 - a * a) * normal_draws
