"""`groundstation status [--json] [--watch]`: what every UAV of the swarm is doing.

A UAV shows from its agent's first state on, before the swarm has an origin: with its
global position, autopilot, modes and GPS/EKF, and why its swarm-frame position is missing.
"""

from __future__ import annotations

import argparse

HELP = "the swarm's status: a table per UAV and swarm figures (--watch: live, --json: one snapshot)"
WATCH_PERIOD_S = 1.0
SNAPSHOT_WAIT_S = 5.0
STATS_WAIT_S = 2.5  # agents publish their stats once a second


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.swarm_control import add_swarm_options

    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--json", action="store_true", help="print one snapshot as JSON and exit")
    mode.add_argument("--watch", action="store_true", help="refresh the table in place until Ctrl-C")
    add_swarm_options(p, force=False, timeout=False)


def snapshot(swarm, stats: dict, now_s: float) -> dict:
    """The JSON document of ``status --json``."""
    import dataclasses
    import math

    from groundstation.status_table import swarm_figures, unplaced_reason
    from groundstation.step_timing import step_timing

    formation = swarm.current.get("formation")
    offsets = formation.offsets_ned_m if formation is not None else None
    fig = swarm_figures(dict(swarm.states), offsets)

    def finite(x):
        return x if isinstance(x, (int, bool)) or (isinstance(x, float) and math.isfinite(x)) else None

    uavs = []
    for uav_id, s in sorted(swarm.states.items()):
        row = dataclasses.asdict(s)
        row["age_s"] = max(0.0, now_s - s.stamp_s)
        row["no_swarm_position"] = unplaced_reason(s)  # why pos_ned_m is null, else null
        st = stats.get(uav_id)
        if st is not None:
            used = sum(link.used for link in st.links)
            lost = sum(link.dropped + link.late + link.stale + link.out_of_range for link in st.links)
            row["link_quality"] = used / (used + lost) if used + lost else None
            row["missed_deadlines"] = st.missed_deadlines
            row["loop_latency_p99_ms"] = st.loop_latency_p99_ms
            row["late_states"] = sum(link.late for link in st.links)
        uavs.append(row)
    return {
        "swarm": swarm.bus.swarm,
        "members": sorted(swarm.members),
        "uavs": uavs,
        "figures": {k: finite(v) for k, v in dataclasses.asdict(fig).items()},
        "step_timing": step_timing(stats.values()).as_dict(),
        "settings": {kind: {"revision": s.revision, **s.body()} for kind, s in sorted(swarm.current.items())},
    }


def run(args: argparse.Namespace) -> int:
    import contextlib
    import json
    import sys
    import threading
    import time

    from agent.stop_signals import StopSignals
    from groundstation.status_table import render_status
    from groundstation.step_timing import step_timing
    from groundstation.swarm_control import swarm_control

    stats: dict = {}
    lock = threading.Condition()

    def on_stats(s, _recv_s):
        with lock:
            stats[s.id] = s
            lock.notify_all()

    # --watch runs until a stop signal, taken without a lock (agent.stop_signals); installed
    # before the bus opens, so that the bus closes whole however many signals come
    with (StopSignals() if args.watch else contextlib.nullcontext()) as signals, \
            swarm_control(args) as swarm:
        swarm.bus.on_stats(on_stats)
        swarm.require_members()
        swarm.wait_states(SNAPSHOT_WAIT_S)  # a snapshot of every member, not just the first
        with lock:  # and their stats (once a second) for the step's timing
            lock.wait_for(lambda: set(swarm.members) <= set(stats), STATS_WAIT_S)
        if args.json:
            with lock:
                print(json.dumps(snapshot(swarm, stats, time.time()), indent=2))
            return 0
        formation = swarm.current.get("formation")
        offsets = formation.offsets_ned_m if formation is not None else None
        tty = sys.stdout.isatty()
        while True:
            table = render_status(dict(swarm.states), time.time(), offsets, expected=len(swarm.members))
            with lock:
                table += "\n" + step_timing(stats.values()).line()
            if not args.watch:
                print(table)
                return 0
            sys.stdout.write(("\x1b[H\x1b[J" if tty else "") + table + "\n(Ctrl-C to quit)\n")
            sys.stdout.flush()
            if signals.wait(WATCH_PERIOD_S):
                return signals.exit_code
