"""A recording (``groundstation record``, or the ``recording`` folder of an ``up`` run) as the
web page replays it: one document with every frame, in the live frames' format
(groundstation.web.view), so the page draws both with the same code, and a time slider
picks the frame.

Positions come from the vehicles' own telemetry on one time grid, the formation in force and
the controller modes from the swarm log, and the figures are computed from those positions
as ``groundstation plot`` does (planar, the paper's metrics). Times are simulated seconds
from the start of the grid, as ``plot`` counts them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agent.maths.metrics import aggregation_coefficient, formation_error, min_separation
from groundstation.record import MANIFEST
from groundstation.recording import load_recording, modes_on_grid, offsets_on_grid, on_grid
from groundstation.web.view import _finite, _vec, slots

PERIOD_S = 0.2  # the grid's step in wall seconds: the live page's 5 Hz


def recording_dir(path: str | Path) -> Path:
    """The recording of ``path``: the folder itself, or an ``up`` run folder's ``recording``."""
    p = Path(path)
    return p / "recording" if not (p / MANIFEST).exists() and (p / "recording" / MANIFEST).exists() else p


def replay_document(path: str | Path) -> dict:
    """Every frame of the recording at ``path`` (RecordingError when it cannot be read)."""
    rec = load_recording(recording_dir(path))
    g = on_grid(rec, PERIOD_S)
    t = (g.t_s - g.t_s[0]) * rec.speedup
    modes = modes_on_grid(rec.swarm, g.ids, g.t_s) if rec.swarm is not None else None
    offsets = offsets_on_grid(rec.swarm, g.t_s)
    frames = []
    history = []
    for k, tk in enumerate(t):
        x = g.pos_ned_m[k]
        f = offsets[k] if offsets is not None else None
        fe = None
        ghost: dict[int, list[float]] = {}
        if f is not None and len(f) >= max(g.ids):
            sel = np.array([i - 1 for i in g.ids])
            fe = _finite(formation_error(x[:, :2], f[sel, :2]))
            ghost = slots({i: tuple(x[j]) for j, i in enumerate(g.ids)}, f)
        point = [round(float(tk), 3), fe, _finite(aggregation_coefficient(x[:, :2])),
                 _finite(min_separation(x)) if len(g.ids) > 1 else None]
        history.append(point)
        frames.append({
            "type": "frame", "t": point[0],
            "uavs": [{"id": i, "pos": _vec(x[j]), "vel": _vec(g.vel_ned_mps[k, j]),
                      "slot": ghost.get(i), "mode": modes[k, j] if modes is not None else "",
                      "alt": _finite(-x[j, 2]), "armed": None, "present": True}
                     for j, i in enumerate(g.ids)],
            "edges": [], "intruders": [],
            "figures": {"reporting": len(g.ids), "formation_error_m": fe,
                        "aggregation_m": point[2], "min_separation_m": point[3]},
            "point": point,
        })
    return {"type": "replay", "recording": str(rec.directory), "speedup": rec.speedup,
            "ids": g.ids, "history": history, "frames": frames}
