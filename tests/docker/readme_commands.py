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
from pathlib import Path

import numpy as np

from agent.maths.metrics import formation_error

REPO = Path(__file__).resolve().parents[2]
BY_HAND = "Flying a swarm by hand"
COMMAND_TIMEOUT_S = 300.0
WAIT_FORMED = "until the formation error is under 1 m"  # a by-hand comment: the user waits
FORMED_ERROR_M = 1.0  # the demo scenario's formed_error_m
FORM_TIMEOUT_S = 180.0  # the demo forms in 20-25 s; a loaded machine is slower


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


class Watch:
    """Every state on the bus while the commands run: which UAVs avoided, and the newest state
    of each (for the formation waits). Separations are not taken from here but from the
    vehicles themselves (tests.faults.vehicle_watch)."""

    def __init__(self, bus) -> None:
        self._lock = threading.Lock()
        self.latest: dict[int, object] = {}
        self.avoiding: set[int] = set()
        bus.on_states(self._on_state)

    def _on_state(self, state, _recv_s) -> None:
        if state.pos_ned_m is None:  # no swarm frame yet: nothing to place
            return
        with self._lock:
            self.latest[state.id] = state
            if state.mode == "avoid":
                self.avoiding.add(state.id)

    def wait_formed(self, bus, error_m: float = FORMED_ERROR_M, timeout_s: float = FORM_TIMEOUT_S) -> float:
        """Wait until the airborne UAVs fly the swarm's formation within ``error_m`` (what the
        README has the user see in `status` before sending an intruder); seconds waited."""
        offsets = np.array(bus.fetch_settings()["formation"].offsets_ned_m, dtype=float)
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            with self._lock:
                flying = [s for s in self.latest.values() if s.armed and s.id <= len(offsets)]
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


def closest_approach(records: list[dict], vehicles) -> tuple[float, str]:
    """The vehicles' own closest approach (metres, by their GLOBAL_POSITION_INT) over the
    block's commands, and a line saying which UAVs and during which command."""
    d, a, b, t, samples = vehicles.min_separation_since(records[0]["start_s"])
    during = next((" ".join(r["argv"]) for r in records if r["start_s"] <= t <= r["end_s"]), "?")
    return d, f"closest approach {d:.2f} m by the vehicles, UAVs {a} and {b}, during `{during}` ({samples} samples)"


def check_avoided(records: list[dict]) -> None:
    """The intruder aimed at the swarm is avoided: some UAV avoided while it flew."""
    toward = [r for r in records if "--toward-swarm" in r["argv"]]
    assert toward and all(r["avoiding"] for r in toward), f"no UAV avoided the intruder: {records}"


def check_flight(records: list[dict], vehicles, collision_distance_m: float = 1.0) -> None:
    """What the block's commands mean: the intruder aimed at the swarm is avoided, and no two
    vehicles came within the collision distance (by their own positions)."""
    check_avoided(records)
    d, line = closest_approach(records, vehicles)
    print(line)
    assert d >= collision_distance_m, line
