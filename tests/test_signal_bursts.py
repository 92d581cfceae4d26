"""A burst of SIGINT and SIGTERM (three of each, 10 ms apart) to each long-running program:
each stops once, cleanly (its usual exit code and closing line, no traceback), and leaves
nothing running. `groundstation up`'s burst is in tests/launcher/test_up_e2e.py.

Before agent.stop_signals, a second signal arriving inside the first one's handler could
deadlock a program for good (issue 18) or cut its clean-up short."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.agent.swarm_harness import Swarm
from tests.bus.conftest import READY_TIMEOUT_S, free_endpoint, read_line_until, spawn
from tests.processes import burst, stop

pytestmark = [pytest.mark.e2e, pytest.mark.signals, pytest.mark.timeout(300)]

EXIT_TIMEOUT_S = 60.0  # generous: a loaded 2-core machine; a deadlocked program never exits
TOP = Path(__file__).resolve().parent


def _bin(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def burst_and_wait(proc: subprocess.Popen) -> tuple[int, str]:
    """Send the burst; the exit code and stderr (the process is killed if it hangs)."""
    burst(proc)
    try:
        code = proc.wait(EXIT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        stop(proc, timeout_s=1)
        raise AssertionError(f"{proc.args[:3]} did not stop within {EXIT_TIMEOUT_S:.0f} s "
                             "of a burst of SIGINT and SIGTERM") from None
    return code, proc.stderr.read()


def closed(proc: subprocess.Popen):
    proc.stdout.close()
    proc.stderr.close()


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    s = Swarm(2, tmp_path_factory.mktemp("bursts"), speedup=2.0, name="bursts").start()
    try:
        yield s
    finally:
        s.stop()


def test_router(tmp_path):
    proc = spawn([_bin("groundstation"), "router", "--listen", free_endpoint()])
    try:
        read_line_until(proc, lambda line: line.startswith("router ready on "), READY_TIMEOUT_S)
        code, err = burst_and_wait(proc)
        assert code == 0 and "Traceback" not in err, err
        assert read_line_until(proc, lambda line: line.startswith("router closed"), 1.0)
    finally:
        stop(proc)
        closed(proc)


def test_simvehicle():
    proc = spawn([_bin("simvehicle"), "--count", "2", "--listen", "udp://127.0.0.1:0"])
    try:
        read_line_until(proc, lambda line: "sysid=2" in line, READY_TIMEOUT_S)
        code, err = burst_and_wait(proc)
        assert code == 0 and err == "", err
    finally:
        stop(proc)
        closed(proc)


def test_swarm_agent(swarm):
    proc = swarm.agents[2]
    burst(proc)
    try:
        code = proc.wait(EXIT_TIMEOUT_S)
    finally:
        stop(proc)
    log = swarm.agent_log(2)
    assert code == 0, log[-3000:]
    assert "agent 2 stopping" in log and "Traceback" not in log, log[-3000:]
    swarm.start_agent(2)  # the swarm as it was, for the other tests


def test_status_watch(swarm):
    proc = spawn([_bin("groundstation"), "status", "--watch", "--zenoh", swarm.endpoint,
                  "--swarm", swarm.name])
    try:
        for _ in range(2):
            read_line_until(proc, lambda line: line.startswith("(Ctrl-C to quit)"), READY_TIMEOUT_S)
        code, err = burst_and_wait(proc)
        assert code == 130 and "Traceback" not in err, err  # SIGINT came first
    finally:
        stop(proc)
        closed(proc)


def test_record(swarm, tmp_path):
    out = tmp_path / "rec"
    proc = spawn([_bin("groundstation"), "record", "--out", str(out), "--vehicles",
                  swarm.urls[1], "--zenoh", swarm.endpoint, "--swarm", swarm.name])
    try:
        # the recorder says so on stderr; read it there until the vehicle is being recorded
        for line in proc.stderr:
            if line.startswith("recording vehicle 1 "):
                break
        else:
            raise AssertionError(f"record ended (rc={proc.wait()}) before recording vehicle 1")
        code, err = burst_and_wait(proc)
        assert code == 0 and "Traceback" not in err, err
        assert f"recording in {out}: vehicle(s) [1]" in err
        assert (out / "uav-1.tlog").stat().st_size > 0
    finally:
        stop(proc)
        closed(proc)


def test_every_test_that_sends_sigint_is_marked_for_the_sigint_ignored_run():
    # CI runs `-m signals` again under a parent that ignores SIGINT (.ci/run): a test that
    # sends SIGINT without the mark would escape that proof
    unmarked = []
    for path in TOP.rglob("test_*.py"):
        text = path.read_text()
        if ("SIGINT" in text or "burst(" in text) and "mark.signals" not in text:
            unmarked.append(str(path.relative_to(TOP)))
    assert not unmarked, f"these send SIGINT but are not marked `signals`: {unmarked}"
