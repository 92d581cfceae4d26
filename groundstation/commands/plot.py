"""`groundstation plot DIR`: figures from a recording (see `groundstation record`).

Positions and velocities come from the vehicles' own GLOBAL_POSITION_INT in the tlogs, put in
the swarm frame and on one time grid; the swarm log adds the formation in force (for the
formation error) and each UAV's controller mode. The trajectory, velocity, formation-error
and C(t) figures are groundstation.plots' own, as for the lock-step simulator.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from groundstation.command_options import parse_origin, say

HELP = "figures from a recording: trajectories, velocities, formation error, C(t), separation, modes"

MODE_ORDER = ("idle", "takeoff", "formation", "avoid", "hold", "land", "rtl")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", metavar="DIR", help="a recording directory")
    parser.add_argument("--out", metavar="DIR", help="where the PNGs go (default DIR/plots)")
    parser.add_argument("--formation", metavar="SHAPE|FILE",
                        help="formation for the error when the recording has no swarm log (v, line, ... or a file)")
    parser.add_argument("--spacing", type=float, default=10.0, metavar="M", help="spacing of a named shape (m)")
    parser.add_argument("--origin", metavar="LAT,LON,ALT", help="swarm origin (default: the recording's)")
    parser.add_argument("--period", type=float, default=0.2, metavar="S", help="time grid step (wall s)")
    parser.add_argument("--speedup", type=float, metavar="F",
                        help="simulated seconds per wall second of the run (default: the recording's, else 1)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from agent.maths.metrics import aggregation_coefficient, formation_error, min_separation
    from agent.maths.shapes import ShapeError, resolve_shape
    from groundstation import plots
    from groundstation.errors import GroundStationError
    from groundstation.recording import load_recording, modes_on_grid, offsets_on_grid, on_grid

    if not args.period > 0:
        raise GroundStationError("--period must be positive")
    rec = load_recording(args.dir, parse_origin(args.origin) if args.origin else None, args.speedup)
    g = on_grid(rec, args.period)
    out = Path(args.out) if args.out else Path(args.dir) / "plots"
    t = (g.t_s - g.t_s[0]) * rec.speedup  # simulated seconds, as the scenario counts them
    n = len(g.ids)
    written = [
        plots.plot_trajectories(out / "trajectories.png", g.pos_ned_m[:, :, :2],
                                title=f"Trajectories of UAVs {', '.join(map(str, g.ids))}"),
        plots.plot_velocities(out / "velocities.png", t, g.vel_ned_mps),
    ]
    modes = modes_on_grid(rec.swarm, g.ids, g.t_s) if rec.swarm is not None else None
    avoid = (modes == "avoid") if modes is not None else None
    planar = g.pos_ned_m[:, :, :2]  # the paper's metrics are planar (north, east)
    written.append(plots.plot_aggregation(out / "aggregation.png", t,
                                          np.array([aggregation_coefficient(x) for x in planar]), avoid))
    offsets = offsets_on_grid(rec.swarm, g.t_s)
    if offsets is None and args.formation:
        try:
            shape = resolve_shape(args.formation, max(g.ids), args.spacing, 2)
        except ShapeError as exc:
            raise GroundStationError(f"--formation: {exc}") from exc
        offsets = [shape] * len(t)
    if offsets is not None:
        rows = np.array(g.ids) - 1
        if any(len(f) < max(g.ids) for f in offsets):
            raise GroundStationError(f"the formation has fewer offsets than the highest UAV id {max(g.ids)}")
        err = np.array([formation_error(x[:, : f.shape[1]], f[rows]) for x, f in zip(planar, offsets)])
        written.append(plots.plot_formation_error(out / "formation_error.png", t, err,
                                                  title="Formation error (recorded)"))
    else:
        say("no formation known (no swarm log, no --formation): formation error skipped")
    if n > 1:
        sep = np.array([min_separation(x) for x in g.pos_ned_m])
        written.append(_plot_min_separation(out / "min_separation.png", t, sep))
    if modes is not None:
        written.append(_plot_modes(out / "modes.png", t, g.ids, modes))
    else:
        say("no swarm log: controller modes skipped")
    for path in written:
        print(path)
    return 0


def _plot_min_separation(path: Path, t, sep) -> Path:
    import matplotlib.pyplot as plt

    from groundstation.plots import _save

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, sep, color="k", lw=1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("minimum separation (m)")
    ax.set_ylim(bottom=0)
    ax.set_title("Closest pair of UAVs")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _plot_modes(path: Path, t, ids, modes) -> Path:
    """One row per UAV, coloured by the controller mode it reported at each time."""
    import matplotlib.pyplot as plt
    import numpy as np

    from groundstation.plots import AVOID_COLOUR, FORMATION_COLOUR, _save

    colours = {"formation": FORMATION_COLOUR, "avoid": AVOID_COLOUR, "idle": "0.85", "takeoff": "tab:green",
               "hold": "tab:purple", "land": "tab:brown", "rtl": "tab:pink"}
    fig, ax = plt.subplots(figsize=(8, 0.5 * len(ids) + 1.5))
    edges = np.append(t, t[-1] + (t[-1] - t[-2] if len(t) > 1 else 1.0))
    seen = set()
    for row, uav_id in enumerate(ids):
        col = modes[:, row]
        start = 0
        for k in range(1, len(col) + 1):
            if k == len(col) or col[k] != col[start]:
                if col[start]:
                    label = None if col[start] in seen else col[start]
                    seen.add(col[start])
                    ax.barh(row, edges[k] - edges[start], left=edges[start], height=0.8,
                            color=colours.get(col[start], "0.5"), label=label)
                start = k
    ax.set_yticks(range(len(ids)), [f"UAV {i}" for i in ids])
    ax.set_xlabel("time (s)")
    ax.set_title("Controller mode over time")
    if seen:
        handles, labels = ax.get_legend_handles_labels()
        order = sorted(range(len(labels)), key=lambda k: MODE_ORDER.index(labels[k]) if labels[k] in MODE_ORDER else 99)
        ax.legend([handles[k] for k in order], [labels[k] for k in order], loc="upper left",
                  bbox_to_anchor=(1.0, 1.0))
    return _save(fig, path)
