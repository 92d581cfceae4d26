"""Figures like the paper's, from plain arrays (so recorded flights and simulations share them).

Arrays: ``time_s`` (T,), ``positions`` / ``velocities`` (T, N, dim) in the swarm frame (north,
east[, down]), ``avoid`` (T, N) bool (the controller each UAV ran), ``intruder_pos`` (T, M, dim).
Maps are drawn as seen from above: east to the right, north up (the paper's V points up).
Every function writes one PNG and returns its path. matplotlib runs on its Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

FORMATION_COLOUR = "tab:blue"
AVOID_COLOUR = "tab:orange"
INTRUDER_COLOUR = "tab:red"


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _draw_links(ax, pos: np.ndarray, edges, **style) -> None:
    for i, j in edges if edges is not None else ():
        ax.plot([pos[i, 1], pos[j, 1]], [pos[i, 0], pos[j, 0]], **style)


def plot_trajectories(path, positions, edges=None, title="Formation process") -> Path:
    """Figs. 5 and 8: each UAV's track, its start (hollow) and end (filled), the links of the
    topology drawn between the final positions."""
    pos = np.asarray(positions, dtype=float)
    fig, ax = plt.subplots(figsize=(7, 6))
    colours = plt.cm.tab20(np.linspace(0, 1, max(pos.shape[1], 2)))
    for i in range(pos.shape[1]):
        ax.plot(pos[:, i, 1], pos[:, i, 0], lw=0.8, color=colours[i % len(colours)])
    ax.scatter(pos[0, :, 1], pos[0, :, 0], s=30, facecolors="none", edgecolors="k", label="start", zorder=3)
    _draw_links(ax, pos[-1], edges, color="0.4", lw=0.8, zorder=2)
    ax.scatter(pos[-1, :, 1], pos[-1, :, 0], s=30, color="k", label="end", zorder=3)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_velocities(path, time_s, velocities, title="Velocities") -> Path:
    """Figs. 6 and 9: each UAV's velocity per axis against time, one panel per axis."""
    vel = np.asarray(velocities, dtype=float)
    names = ["north (X)", "east (Y)", "down (Z)"][: vel.shape[2]]
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.6 * len(names)), sharex=True)
    axes = np.atleast_1d(axes)
    for k, ax in enumerate(axes):
        ax.plot(time_s, vel[:, :, k], lw=0.8)
        ax.set_ylabel(f"v {names[k]} (m/s)")
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time (s)")
    return _save(fig, path)


def plot_avoidance_frames(path, time_s, positions, velocities, avoid, intruder_pos,
                          frames=None, c_m: float | None = None, title="Avoiding a mobile obstacle") -> Path:
    """Fig. 10: six snapshots around the intruder's pass; UAVs in formation mode blue, in
    avoidance orange, a short line along each UAV's velocity, the intruder as a red arrow
    (with its safe-distance circle c when given)."""
    pos = np.asarray(positions, dtype=float)
    vel = np.asarray(velocities, dtype=float)
    avoid = np.asarray(avoid, dtype=bool)
    ipos = np.asarray(intruder_pos, dtype=float)
    t_count = len(pos)
    if frames is None:
        active = np.flatnonzero(avoid.any(axis=1))
        if len(active) and ipos.shape[1]:
            # around the pass: first avoidance, halfway, closest approach to the swarm's centre,
            # as long again after it, and the end of the run
            first = int(active[0])
            gap = np.linalg.norm(ipos[:, :, :2] - pos[:, None, :, :2].mean(axis=2), axis=2).min(axis=1)
            closest = max(int(np.argmin(gap)), first)
            span = max(closest - first, 2)
            frames = [max(first - span, 0), first, (first + closest) // 2, closest,
                      min(closest + 2 * span, t_count - 1), t_count - 1]
        else:
            frames = np.linspace(0, t_count - 1, 6).astype(int).tolist()
    fig, axes = plt.subplots(2, 3, figsize=(12, 8))
    # one scale for all frames: the largest spread of a frame about its own centre
    spread = pos[frames][..., :2] - pos[frames][..., :2].mean(axis=1, keepdims=True)
    half = max(float(np.max(np.abs(spread))) + 4.0, (c_m or 0.0) + 4.0, 10.0)
    for label, ax, t in zip("abcdef", axes.ravel(), frames):
        here = pos[t].mean(axis=0)
        colour = np.where(avoid[t], AVOID_COLOUR, FORMATION_COLOUR)
        tip = pos[t] + vel[t] * 0.5
        for i in range(pos.shape[1]):
            ax.plot([pos[t, i, 1], tip[i, 1]], [pos[t, i, 0], tip[i, 0]], color=colour[i], lw=1)
        ax.scatter(pos[t, :, 1], pos[t, :, 0], s=18, c=colour, zorder=3)
        for m in range(ipos.shape[1]):
            p = ipos[t, m]
            d = (ipos[min(t + 1, t_count - 1), m] - ipos[max(t - 1, 0), m])
            if np.linalg.norm(d) > 0:
                d = d / np.linalg.norm(d) * 3.0
            ax.annotate("", xy=(p[1] + d[1], p[0] + d[0]), xytext=(p[1], p[0]),
                        arrowprops=dict(color=INTRUDER_COLOUR, width=2, headwidth=8))
            if c_m:
                ax.add_patch(plt.Circle((p[1], p[0]), c_m, color=INTRUDER_COLOUR, fill=False, ls="--", lw=0.7))
        ax.set_xlim(here[1] - half, here[1] + half)
        ax.set_ylim(here[0] - half, here[0] + half)
        ax.set_aspect("equal")
        ax.set_title(f"({label}) t = {time_s[t]:.1f} s, {int(avoid[t].sum())} avoiding")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("east (m)")
    for ax in axes[:, 0]:
        ax.set_ylabel("north (m)")
    fig.suptitle(title)
    return _save(fig, path)


def plot_aggregation(path, time_s, aggregation, avoid=None, title="Aggregation coefficient C") -> Path:
    """Fig. 11: C(t), with the time when any UAV avoids shaded."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(time_s, aggregation, color="k", lw=1)
    if avoid is not None:
        any_avoid = np.asarray(avoid, dtype=bool).any(axis=1)
        ax.fill_between(time_s, 0, 1, where=any_avoid, transform=ax.get_xaxis_transform(),
                        color=AVOID_COLOUR, alpha=0.25, label="some UAV avoiding")
        if any_avoid.any():
            ax.legend(loc="best")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("C (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_formation_error(path, time_s, formation_error, predicted_radius=None, sigma=None,
                         tolerance_m=None, title="Formation error") -> Path:
    """The formation error on a log scale, with the envelope radius^t the spectral analysis
    predicts (anchored near the end of the run) and the convergence tolerance."""
    err = np.asarray(formation_error, dtype=float)
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.semilogy(time_s, np.maximum(err, 1e-12), color="k", lw=1, label="simulated")
    if predicted_radius is not None and sigma and 0 < predicted_radius < 1 and err[-1] > 0:
        steps = np.asarray(time_s) / sigma
        # anchored at the peak of the last tenth of the run: the error oscillates under its envelope
        tail = max(len(err) // 10, 1)
        k = len(err) - tail + int(np.argmax(err[-tail:]))
        ref = err[k] * predicted_radius ** (steps - steps[k])
        ax.semilogy(time_s, ref, ls="--", color="tab:green", lw=1,
                    label=f"spectral radius {predicted_radius:.4f}^t")
        ax.set_ylim(max(err.min(), 1e-12) / 3, err.max() * 3)
    if tolerance_m:
        ax.axhline(tolerance_m, color="tab:red", lw=0.8, ls=":", label=f"tolerance {tolerance_m} m")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("error (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best")
    return _save(fig, path)
