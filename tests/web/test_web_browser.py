"""`groundstation web`, started by `groundstation up`, in a real headless browser against a
running 3-UAV swarm: the page loads and shows the 3 UAVs, its takeoff and start buttons fly
them (their markers move, their links show), the formation-error plot grows, a `formation
set` from the CLI shows on the page within 2 s, an intruder shows with its track, and its land
button lands the swarm, as the agents' states on the bus say. A screenshot stays in the run
folder. Then `groundstation web --replay` of that run's recording: the slider moves the
markers."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import threading
import time

import pytest

from agent.bus.session import SwarmBus
from tests.launcher.test_up_e2e import Up
from tests.processes import console_script, popen, stop
from tests.web.browser import chromium

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(400)]

SPEEDUP = "2"  # as the other `up` tests: faster stales the neighbours on a loaded 2-core machine
SETTLE_S = 120.0  # generous waits: the machine may be loaded
#: set to a path to keep the screenshot there too (docs/img/web.png for the README)
SCREENSHOT_ENV = "SWARM_WEB_SCREENSHOT"


def page_value(driver, script: str):
    return driver.execute_script(script)


def wait_page(driver, script: str, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while True:
        value = driver.execute_script(script)
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"the page did not show {what} within {timeout_s} s")
        time.sleep(0.1)  # the page redraws at 5 Hz


MARKERS = """return Array.from(document.querySelectorAll('#map g.uav')).map(
    g => [+g.dataset.id, +g.dataset.n, +g.dataset.e, g.dataset.mode]);"""
FE_POINTS = "const l = document.getElementById('plot-fe-line'); return l ? +l.dataset.count : 0;"


class States:
    """The agents' newest states, from a bus client of the test's own."""

    def __init__(self, endpoint: str):
        self.bus = SwarmBus(endpoint).open()
        self.latest = {}
        self.cond = threading.Condition()
        self.bus.on_states(self._on)

    def _on(self, state, _recv_s):
        with self.cond:
            self.latest[state.id] = state
            self.cond.notify_all()

    def wait(self, predicate, timeout_s: float, what: str):
        with self.cond:
            if not self.cond.wait_for(lambda: predicate(dict(self.latest)), timeout_s):
                summary = {i: (s.mode, s.flight_mode, s.armed, s.relative_alt_m)
                           for i, s in sorted(self.latest.items())}
                raise AssertionError(f"timed out waiting for {what}: {summary}")


def click(driver, button_id: str) -> str:
    driver.find_element("id", button_id).click()
    return wait_page(driver, "const r = document.getElementById('reply'); "
                     "return r.dataset.ok !== undefined && !r.textContent.endsWith('sending...') "
                     "? r.textContent : '';", SETTLE_S, f"the answer to {button_id}")


def test_live_page_flies_and_lands_a_swarm(kept_on_failure):
    driver = chromium()
    up = Up(kept_on_failure, "--vehicles", "3", "--speedup", SPEEDUP)
    states = None
    try:
        assert up.wait_line("swarm up", timeout_s=SETTLE_S), up.stderr()
        (line,) = [line for line in up.lines if line.startswith("web view http")]
        url = re.search(r"http://\S+", line).group(0)
        (web,) = [p for p in up.processes() if p["name"] == "web"]
        endpoint = web["argv"][web["argv"].index("--zenoh") + 1]
        states = States(endpoint)

        driver.get(url)
        wait_page(driver, "return document.querySelectorAll('#map g.uav').length === 3 "
                  "&& +document.body.dataset.frames > 2", SETTLE_S, "3 UAV markers")
        assert page_value(driver, "return document.getElementById('link-state').textContent") == "live"

        answer = click(driver, "btn-takeoff")
        assert "running on 3/3 UAVs" in answer, answer
        states.wait(lambda s: len(s) == 3 and all(x.relative_alt_m and x.relative_alt_m > 5 for x in s.values()),
                    SETTLE_S, "the takeoff")
        answer = click(driver, "btn-start")
        assert "running on 3/3 UAVs" in answer, answer
        before = {m[0]: m[1:3] for m in page_value(driver, MARKERS)}
        fe_before = page_value(driver, FE_POINTS)

        def moved():
            now = {m[0]: m[1:3] for m in page_value(driver, MARKERS)}
            return len(now) == 3 and all(abs(now[i][0] - before[i][0]) + abs(now[i][1] - before[i][1]) > 1.0
                                         for i in now)
        deadline = time.monotonic() + SETTLE_S
        while not moved():
            assert time.monotonic() < deadline, f"markers did not move: {before} -> {page_value(driver, MARKERS)}"
            time.sleep(0.2)
        assert page_value(driver, FE_POINTS) > fe_before  # the formation-error plot grows
        assert page_value(driver, "return document.querySelectorAll('#map .ghost').length") == 3

        # a formation set from the CLI shows on the page within 2 s of the command's end
        done = subprocess.run([console_script("groundstation"), "formation", "set", "line",
                               "--zenoh", endpoint], capture_output=True, text=True, timeout=SETTLE_S)
        finished_s = time.monotonic()
        assert done.returncode == 0, done.stdout + done.stderr
        wait_page(driver, "const r = document.querySelector('#settings tr[data-kind=formation]'); "
                  "return r && r.textContent.includes('shape=\"line\"');", 2.0, "the new formation")
        shown_s = time.monotonic() - finished_s
        assert page_value(driver, "return document.querySelectorAll('#map line.edge.used').length") >= 1

        # an intruder shows with its radius and track while it crosses (the picture kept)
        intruder = popen([console_script("groundstation"), "intruder", "inject", "--toward-swarm",
                          "--from-distance", "25", "--speed", "3", "--radius", "1.5",
                          "--speedup", SPEEDUP, "--zenoh", endpoint],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            wait_page(driver, "return document.querySelectorAll('#map circle.intruder').length === 1 "
                      "&& document.querySelector('#map polyline.track') !== null", SETTLE_S, "the intruder")
            time.sleep(2.0)  # closer to the swarm, for the picture
            shot = up.run_dir / "web.png"
            driver.save_screenshot(str(shot))
        finally:
            assert stop(intruder) in (0, 143, -15), intruder.stderr.read()
            intruder.stderr.close()
        assert shot.stat().st_size > 10_000
        if os.environ.get(SCREENSHOT_ENV):
            shutil.copyfile(shot, os.environ[SCREENSHOT_ENV])

        answer = click(driver, "btn-land")
        assert "land for every UAV; running on 3/3 UAVs" in answer, answer
        states.wait(lambda s: all(x.mode == "land" and (not x.armed or (x.relative_alt_m or 0) < 0.5)
                                  for x in s.values()), SETTLE_S, "the swarm to land")
        events = page_value(driver, "return document.getElementById('events').textContent")
        assert "flight land sent by groundstation" in events and "formation line" in events
        print(f"formation set shown {shown_s:.2f} s after the CLI ended; screenshot {shot}")
        states.bus.close()
        states = None
        run_dir = up.run_dir
        up.close()  # the recorder stops with it: its recording is complete
        up = None
        replay_in_browser(driver, run_dir)
    finally:
        driver.quit()
        if states is not None:
            states.bus.close()
        if up is not None:
            up.close()


def replay_in_browser(driver, run_dir):
    """`groundstation web --replay` of the flight just recorded: the slider moves the markers."""
    proc = popen([console_script("groundstation"), "web", "--replay", str(run_dir),
                  "--listen", "127.0.0.1:0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # the ready line, or nothing if it failed
        assert line.startswith("web view on http"), line + proc.stderr.read()
        driver.get(re.search(r"http://\S+", line).group(0))
        wait_page(driver, "return document.querySelectorAll('#map g.uav').length === 3", SETTLE_S,
                  "the recording's 3 UAVs")
        assert page_value(driver, "return document.getElementById('buttons').hidden")  # no commands
        last = page_value(driver, "return +document.getElementById('slider').max")
        assert last > 50  # a flight of tens of seconds at 5 frames a second
        start = {m[0]: m[1:3] for m in page_value(driver, MARKERS)}
        farthest = dict.fromkeys(start, 0.0)
        for k in (last // 4, last // 2, 3 * last // 4, last):  # the slider through the flight
            driver.execute_script(f"const s = document.getElementById('slider'); s.value = {k}; "
                                  "s.dispatchEvent(new Event('input'));")
            for i, n, e, _mode in page_value(driver, MARKERS):
                farthest[i] = max(farthest[i], abs(n - start[i][0]) + abs(e - start[i][1]))
        assert all(d > 1.0 for d in farthest.values()), farthest
        assert page_value(driver, "return document.querySelectorAll('#plot-fe .cursor').length") == 1
    finally:
        stop(proc)
        proc.stdout.close()
        proc.stderr.close()

