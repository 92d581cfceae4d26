"""The README's by-hand block, as the tests run it against a live swarm.

The block is read from README.md itself, so the commands a user copies are the ones tested.
Tests never use the default ports: each command is pointed at the test's swarm (its ``--zenoh``
endpoint, its vehicles' URLs for ``--count N``) and is otherwise run as written, from the
repository's root (the examples/ paths are relative to it).
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import NamedTuple

import numpy as np

from agent.loop import FLYING_MODES
from agent.maths.metrics import formation_error

REPO = Path(__file__).resolve().parents[2]
BY_HAND = "Flying a swarm by hand"
COMMAND_TIMEOUT_S = 300.0
WAIT_FORMED = "until the formation error is under 1 m"  # a by-hand comment: the user waits
FORMED_ERROR_M = 1.0  # the demo scenario's formed_error_m
FORM_TIMEOUT_S = 180.0  # the demo forms in 20-25 s; a loaded machine is slower
#: What the agents said is kept this long (wall s), so that a close approach comes with it.
HISTORY_S = 600.0
STORY_S = 3.0  # the pair's states told from this long before their closest approach to after


def by_hand_commands(readme: Path = REPO / "README.md") -> list[tuple[list[str], bool]]:
    """The ground-station commands of the by-hand block, after the line that starts the swarm;
    each with whether its comment has the user wait for the formation to form (WAIT_FORMED)."""
    text = readme.read_text()
    block = text[text.index(BY_HAND):].split("```", 2)[1]
    commands = []
    for line in block.splitlines():
        line, _, comment = line.partition("#")
        line = line.strip().rstrip("&").strip()
        if line.startswith("groundstation ") and shlex.split(line)[1] != "up":
            commands.append((shlex.split(line), WAIT_FORMED in comment))
    return commands


def for_swarm(argv: list[str], zenoh: str, vehicle_urls: list[str], speedup: float = 1.0) -> list[str]:
    """``argv`` aimed at the test's swarm instead of the default ports, and at its speed: an
    intruder is played in the swarm's simulated time (``--speedup``, 1 unless given)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] == "--zenoh":
            out += ["--zenoh", zenoh]
            i += 2
        elif argv[i] == "--count":
            out += ["--vehicles", ",".join(vehicle_urls)]
            i += 2
        else:
            out.append(argv[i])
            i += 1
    if "--zenoh" not in out:
        out += ["--zenoh", zenoh]
    if speedup != 1.0 and out[1:3] == ["intruder", "inject"]:
        out += ["--speedup", f"{speedup:g}"]
    return out


class _Told(NamedTuple):
    id: int
    slot: int | None
    mode: str
    shielded: bool
    pos_ned_m: tuple | None
    vel_ned_mps: tuple
    cmd_vel_ned_mps: tuple | None
    stamp_s: float


class Watch:
    """Every state on the bus while the commands run: which UAVs avoided, the newest state of
    each (for the formation waits), and what the agents said of themselves (states and stats)
    for telling the story of a close approach (:meth:`story`). Separations are not taken from
    here but from the vehicles themselves (tests.faults.vehicle_watch)."""

    def __init__(self, bus) -> None:
        self._lock = threading.Lock()
        self.latest: dict[int, object] = {}
        self.avoiding: set[int] = set()
        # (wall s received, the fields a story tells): whole states at 10 Hz per UAV for the
        # block's minutes would hold a hundred MB
        self._states: deque = deque()
        self._stats: deque = deque()  # (wall s received, stats)
        bus.on_states(self._on_state)
        bus.on_stats(self._on_stats)

    def _on_state(self, state, recv_s) -> None:
        with self._lock:
            _keep(self._states, recv_s, _Told(state.id, state.slot, state.mode, state.shielded, state.pos_ned_m,
                                              state.vel_ned_mps, state.cmd_vel_ned_mps, state.stamp_s))
            if state.pos_ned_m is None:  # no swarm frame yet: nothing to place
                return
            self.latest[state.id] = state
            if state.mode == "avoid":
                self.avoiding.add(state.id)

    def _on_stats(self, stats, recv_s) -> None:
        with self._lock:
            _keep(self._stats, recv_s, stats)

    def story(self, a: int, b: int, t_s: float) -> str:
        """What UAVs ``a`` and ``b`` said around wall time ``t_s``: each state within STORY_S
        (slot, mode, whether the shield acted, position, velocity, the command flown, age when
        it came in), and what their stats counted over that time."""
        with self._lock:
            states = [(r, s) for r, s in self._states if s.id in (a, b) and abs(r - t_s) <= STORY_S]
            stats = [(r, s) for r, s in self._stats if s.id in (a, b)]
        lines = [f"states of UAVs {a} and {b} around their closest approach (s after it, as received):"]
        for r, s in states:
            lines.append(f"  {r - t_s:+6.2f} UAV {s.id:3d} slot {s.slot} {s.mode:9s} shielded {int(s.shielded)} "
                         f"pos {_xyz(s.pos_ned_m)} vel {_xyz(s.vel_ned_mps)} cmd {_xyz(s.cmd_vel_ned_mps)} "
                         f"age {r - s.stamp_s:.3f} s")
        for uav in (a, b):
            before = [s for r, s in stats if s.id == uav and r <= t_s - STORY_S]
            after = [s for r, s in stats if s.id == uav and r >= t_s + STORY_S]
            if before and after:
                x, y = before[-1], after[0]
                links = {link.peer_id: link for link in y.links}
                old = {link.peer_id: link for link in x.links}
                other = b if uav == a else a
                link = (f"; its link to {other}: late +{links[other].late - old[other].late}, "
                        f"stale +{links[other].stale - old[other].stale}"
                        if other in links and other in old else "")
                lines.append(f"  UAV {uav} from {x.stamp_s - t_s:+.1f} s to {y.stamp_s - t_s:+.1f} s: "
                             f"steps +{y.steps - x.steps}, missed deadlines +{y.missed_deadlines - x.missed_deadlines}, "
                             f"shield +{y.shield_interventions - x.shield_interventions} "
                             f"(infeasible +{y.shield_infeasible_steps - x.shield_infeasible_steps}), "
                             f"other-slot states +{y.other_slot_states - x.other_slot_states}, "
                             f"vehicle unhealthy steps +{y.vehicle_unhealthy_steps - x.vehicle_unhealthy_steps}, "
                             f"compute lateness p99 {y.compute_lateness_p99_ms} ms{link}")
        return "\n".join(lines)

    def wait_formed(self, bus, error_m: float = FORMED_ERROR_M, timeout_s: float = FORM_TIMEOUT_S) -> float:
        """Wait until every UAV flies the swarm's formation (agent in formation flight) within
        ``error_m`` (what the README has the user see in `status` before sending an
        intruder); seconds waited."""
        offsets = np.array(bus.fetch_settings()["formation"].offsets_ned_m, dtype=float)
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            with self._lock:
                flying = [s for s in self.latest.values()
                          if s.mode in FLYING_MODES and s.id <= len(offsets)]
                pos = np.array([s.pos_ned_m[: offsets.shape[1]] for s in flying])
                ids = [s.id - 1 for s in flying]
            if len(flying) == len(offsets) and formation_error(pos, offsets[ids]) < error_m:
                return time.monotonic() - t0
            time.sleep(0.2)  # the poll of a condition the bus callbacks update
        raise AssertionError(f"the swarm did not form within {timeout_s:g} s")

    def take_avoiding(self) -> set[int]:
        with self._lock:
            seen, self.avoiding = self.avoiding, set()
            return seen


def _keep(history: deque, recv_s: float, item) -> None:
    history.append((recv_s, item))
    while history[0][0] < recv_s - HISTORY_S:
        history.popleft()


def _xyz(vec) -> str:
    return "-" if vec is None else "(" + ", ".join(f"{c:.2f}" for c in vec) + ")"


def run_by_hand(zenoh: str, vehicle_urls: list[str], watch: Watch, bus, speedup: float = 1.0) -> list[dict]:
    """Runs every by-hand command against the swarm (flying at ``speedup``); each must exit 0; where the README has the
    user wait for the formation, the test waits for it on the bus. One record per command: its
    argv, its wall-clock start and end (time.time()) and the UAVs seen avoiding while it ran."""
    records = []
    watch.take_avoiding()
    for argv, wait_formed in by_hand_commands():
        cmd = for_swarm(argv, zenoh, vehicle_urls, speedup)
        t0, started_s = time.monotonic(), time.time()
        done = subprocess.run([sys.executable, "-m", "groundstation.cli", *cmd[1:]], cwd=REPO,
                              capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)
        assert done.returncode == 0, (f"README command {' '.join(argv)} exited {done.returncode}:\n"
                                      f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
        if wait_formed:
            print(f"formed after {watch.wait_formed(bus):.1f} s of waiting")
        records.append({"argv": argv, "wall_s": round(time.monotonic() - t0, 1),
                        "start_s": started_s, "end_s": time.time(),
                        "avoiding": sorted(watch.take_avoiding())})
        print(f"{' '.join(argv)}: {records[-1]['wall_s']} s, avoiding {records[-1]['avoiding']}")
    return records


def closest_approach(records: list[dict], vehicles, watch: Watch | None = None,
                     collision_distance_m: float = 1.0) -> tuple[float, str]:
    """The vehicles' own closest approach (metres, by their GLOBAL_POSITION_INT) over the
    block's commands, and a line saying which UAVs and during which command; with ``watch``,
    under the collision distance, followed by what the two agents said then (:meth:`Watch.story`)."""
    d, a, b, t, samples = vehicles.min_separation_since(records[0]["start_s"])
    during = next((" ".join(r["argv"]) for r in records if r["start_s"] <= t <= r["end_s"]), "?")
    line = f"closest approach {d:.2f} m by the vehicles, UAVs {a} and {b}, during `{during}` ({samples} samples)"
    if watch is not None and d < collision_distance_m:
        line += "\n" + watch.story(a, b, t)
    return d, line


def check_avoided(records: list[dict]) -> None:
    """The intruder aimed at the swarm is avoided: some UAV avoided while it flew."""
    toward = [r for r in records if "--toward-swarm" in r["argv"]]
    assert toward and all(r["avoiding"] for r in toward), f"no UAV avoided the intruder: {records}"


def check_flight(records: list[dict], vehicles, watch: Watch, collision_distance_m: float = 1.0) -> None:
    """What the block's commands mean: the intruder aimed at the swarm is avoided, and no two
    vehicles came within the collision distance (by their own positions)."""
    check_avoided(records)
    d, line = closest_approach(records, vehicles, watch, collision_distance_m)
    print(line)
    assert d >= collision_distance_m, line
