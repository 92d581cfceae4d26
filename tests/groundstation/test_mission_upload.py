"""`groundstation mission` against real simvehicle processes, checked by an independent client.

Every vehicle's mission is read back with MAVSDK (its own implementation of the mission
protocol), not with the code under test.
"""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agent.maths.shapes import make_shape
from agent.vehicle.mission import MissionItem, differences, flown_items
from groundstation.mission_upload import Outcome, direct_targets, upload_targets
from groundstation.missions import load_mission, offset_copy, parse_mission
from tests.groundstation.simvehicles import HOME, SimVehicles
from tests.groundstation.test_mission_files import PLAN_ITEMS, WPL, plan

pytestmark = pytest.mark.e2e

ORIGIN_ARG = ",".join(map(str, HOME))
CLI_TIMEOUT_S = 120


def gs(*args: str, timeout_s: float = CLI_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *args], capture_output=True,
                          text=True, timeout=timeout_s)


def mavsdk_missions(urls: list[str]) -> dict[int, list[MissionItem]]:
    """sysid -> the mission each vehicle reports, in its own layout, downloaded by MAVSDK."""
    import mavsdk
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

    mavsdk.log_subscribe(lambda *_: True)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        for url in urls:
            sdk.add_any_connection(url)
        deadline = time.monotonic() + 20
        while not (sdk.system_count() == len(urls) and all(s.is_connected() for s in sdk.get_systems())):
            assert time.monotonic() < deadline, "MAVSDK did not see every vehicle"
            time.sleep(0.05)
        out = {}
        for system in sdk.get_systems():
            items = MissionRaw(system).download_mission()
            out[system.get_system_id()] = [
                MissionItem(frame={5: 0, 6: 3}.get(i.frame, i.frame), command=i.command, param1=i.param1,
                            param2=i.param2, param3=i.param3, param4=i.param4, x=i.x, y=i.y, z=i.z,
                            autocontinue=i.autocontinue) for i in items]
        return out
    finally:
        sdk.destroy()
        mavsdk.log_unsubscribe()


def flown(urls: list[str], ardupilot_ids: set[int]) -> dict[int, list[MissionItem]]:
    return {i: flown_items(items, i in ardupilot_ids) for i, items in mavsdk_missions(urls).items()}


@pytest.fixture(scope="module")
def swarm():
    """Two ArduCopter-like vehicles (ids 1, 2) and one PX4-like (id 3), in separate processes;
    shared by the tests of this module, each of which uploads the mission it starts from."""
    with SimVehicles(2, "ardupilot", sysid=1) as apm, SimVehicles(1, "px4", sysid=3) as px4:
        yield apm, px4


def _expected(mission, offsets) -> dict[int, list[MissionItem]]:
    return {i: list(offset_copy(mission, offsets[i - 1], HOME).items) for i in (1, 2, 3)}


@pytest.mark.parametrize("kind", ["plan", "waypoints"])
def test_mission_file_reaches_every_vehicle_as_its_offset_copy(swarm, tmp_path, kind):
    apm, px4 = swarm
    urls = apm.urls + px4.urls
    text = json.dumps(plan(PLAN_ITEMS)) if kind == "plan" else WPL
    path = tmp_path / f"route.{kind}"
    path.write_text(text)
    done = gs("mission", "upload", str(path), "--vehicles", ",".join(urls), "--formation", "v",
              "--spacing", "8", "--origin", ORIGIN_ARG)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("uploaded") == 3
    assert "(3/3 vehicles done)" in done.stderr

    mission = parse_mission(text)
    expected = _expected(mission, make_shape("v", 3, 8.0))
    got = flown(urls, {1, 2})
    for uav_id in (1, 2, 3):
        assert differences(expected[uav_id], got[uav_id]) == [], uav_id
    # the copies really differ by the offsets (not one mission three times)
    assert len({tuple(it.y for it in got[i]) for i in (1, 2, 3)}) == 3

    # and `mission download` gives back a file that loads to the same items
    down = gs("mission", "download", "--id", "3", "--vehicles", ",".join(urls))
    assert down.returncode == 0, down.stderr
    assert differences(expected[3], list(parse_mission(down.stdout).items)) == []


def _upload_ok(path, urls) -> None:
    """The mission a test starts from, in a line 6 m apart (in-process: the CLI is tested above)."""
    report = asyncio.run(upload_targets(direct_targets(urls), load_mission(path),
                                        make_shape("line", len(urls), 6.0), HOME, say=lambda _text: None))
    assert report.exit_code == 0, [v.error for v in report.vehicles]


def test_malformed_file_is_refused_naming_the_line_and_nothing_is_uploaded(swarm, tmp_path):
    apm, px4 = swarm
    urls = apm.urls + px4.urls
    good = tmp_path / "good.waypoints"
    good.write_text(WPL)
    _upload_ok(good, urls)
    before = flown(urls, {1, 2})
    assert all(len(items) == 5 for items in before.values())

    # the last line is broken, so an uploader that streamed items as it parsed would have
    # changed the vehicles before noticing
    lines = WPL.splitlines()
    lines[-1] = lines[-1].replace("47.3977", "nan")
    bad = tmp_path / "bad.waypoints"
    bad.write_text("\n".join(lines) + "\n")
    done = gs("mission", "upload", str(bad), "--vehicles", ",".join(urls), "--formation", "v",
              "--origin", ORIGIN_ARG)
    assert done.returncode == 2
    assert f"{bad}: line 7: MAV_CMD_NAV_WAYPOINT: latitude is not a finite number" in done.stderr
    assert flown(urls, {1, 2}) == before


def test_a_vehicle_that_never_answers_means_nothing_is_uploaded(swarm, tmp_path):
    apm, px4 = swarm
    good = tmp_path / "good.waypoints"
    good.write_text(WPL)
    _upload_ok(good, apm.urls)
    before = flown(apm.urls, {1, 2})

    with SimVehicles(1, "ardupilot", sysid=9) as silent:
        nobody = silent.urls[0]  # a real address, whose vehicle is frozen for the whole upload
        silent.pause()
        new = tmp_path / "new.plan"
        new.write_text(json.dumps(plan(PLAN_ITEMS)))
        done = gs("mission", "upload", str(new), "--vehicles", ",".join(apm.urls + [nobody]),
                  "--formation", "line", "--origin", ORIGIN_ARG, "--timeout", "6")
        silent.resume()
    assert done.returncode == 1, done.stderr
    assert "nothing uploaded: 1 vehicle(s) did not answer" in done.stderr
    assert f"{nobody}: no HEARTBEAT from a vehicle within 6 s" in done.stdout
    assert flown(apm.urls, {1, 2}) == before


def _long_wpl(n: int) -> str:
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME[0]}\t{HOME[1]}\t{HOME[2]}\t1"]
    for k in range(1, n + 1):
        lines.append(f"{k}\t0\t3\t16\t0\t0\t0\t0\t{HOME[0] + 1e-5 * k:.7f}\t{HOME[1]:.7f}\t20\t1")
    return "\n".join(lines) + "\n"


def test_client_killed_mid_upload_leaves_the_old_mission(tmp_path):
    with SimVehicles(1, "ardupilot", sysid=1) as apm:
        good = tmp_path / "good.waypoints"
        good.write_text(WPL)
        _upload_ok(good, apm.urls)
        before = flown(apm.urls, {1})

        big = tmp_path / "big.waypoints"
        big.write_text(_long_wpl(600))
        proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "mission", "upload", str(big),
                                 "--vehicles", apm.urls[0], "--origin", ORIGIN_ARG],
                                stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
        try:
            for line in proc.stderr:
                if "items sent" in line:  # the first progress line: item 1 of 601 is on its way
                    proc.send_signal(signal.SIGKILL)
                    break
        finally:
            proc.kill()
            proc.wait(timeout=30)
            proc.stderr.close()
        assert proc.returncode == -signal.SIGKILL
        assert flown(apm.urls, {1}) == before

        # the vehicle is not stuck in the broken transfer: the next upload goes through
        _upload_ok(big, apm.urls)
        assert len(flown(apm.urls, {1})[1]) == 600


def test_a_vehicle_failing_mid_upload_gives_every_vehicle_its_old_mission_back(swarm, tmp_path):
    apm, px4 = swarm
    urls = apm.urls + px4.urls
    good = parse_mission(WPL)
    old_offsets = make_shape("line", 3, 6.0)
    _upload_ok(_write(tmp_path / "good.waypoints", WPL), urls)
    before = flown(urls, {1, 2})

    lines: list[str] = []

    def say(text: str) -> None:
        lines.append(text)
        if text.startswith("vehicle 3: ") and "items sent" in text and px4.proc.poll() is None:
            px4.pause()  # PX4-like vehicle 3 freezes in the middle of its upload

    new = parse_mission(_long_wpl(40))
    report = asyncio.run(upload_targets(direct_targets(urls, item_timeout_s=0.5), new, make_shape("v", 3, 8.0),
                                        HOME, say=say))
    px4.resume()
    outcomes = {v.sysid: v.outcome for v in report.vehicles}
    assert outcomes[1] is Outcome.KEPT_OLD and outcomes[2] is Outcome.KEPT_OLD
    assert outcomes[3] is Outcome.UNKNOWN  # frozen through its restore too: we cannot know
    assert report.exit_code == 3
    assert any("restoring the old mission on 3 vehicle(s)" in line for line in lines)
    # 1 and 2 had taken the new mission and were given the old one back; 3 (PX4 keeps a
    # mission until an upload completes) never lost it
    assert flown(urls, {1, 2}) == before
    assert differences(list(offset_copy(good, old_offsets[2], HOME).items), before[3]) == []


def _write(path, text):
    path.write_text(text)
    return path


def test_clear_start_and_pause(swarm, tmp_path):
    apm, px4 = swarm
    urls = apm.urls + px4.urls
    _upload_ok(_write(tmp_path / "good.waypoints", WPL), urls)
    start = gs("mission", "start", "--vehicles", ",".join(urls))
    assert start.returncode == 0, start.stdout + start.stderr
    assert start.stdout.count("mission started") == 3
    pause = gs("mission", "pause", "--vehicles", ",".join(urls), "--ids", "1,3")
    assert pause.returncode == 0, pause.stdout + pause.stderr
    assert pause.stdout.count("vehicle ") == 2
    cleared = gs("mission", "clear", "--vehicles", ",".join(urls))
    assert cleared.returncode == 0, cleared.stdout + cleared.stderr
    assert flown(urls, {1, 2}) == {1: [], 2: [], 3: []}


def test_with_the_bus_the_swarms_formation_is_used_and_the_agents_get_the_route(swarm, tmp_path):
    import queue

    from agent.bus.payloads import GainsSetting
    from agent.bus.session import SwarmBus
    from groundstation.missions import route_ned
    from tests.groundstation.swarm_feed import OFFSETS, SWARM, Router, SwarmFeed

    apm, px4 = swarm
    urls = apm.urls + px4.urls
    _upload_ok(_write(tmp_path / "start.plan", json.dumps(plan(PLAN_ITEMS))), urls)
    before = flown(urls, {1, 2})
    router = Router()
    feed = SwarmFeed(router.endpoint)  # serves the swarm's origin and formation, as agents do
    heard: queue.Queue = queue.Queue()
    listener = SwarmBus(router.endpoint, SWARM).open()
    path = _write(tmp_path / "route.waypoints", WPL)
    upload = ("mission", "upload", str(path), "--vehicles", ",".join(urls), "--zenoh", router.endpoint,
              "--swarm", SWARM)
    try:
        listener.on_settings(lambda setting, _recv_s: heard.put(setting))
        # gains that are stable in formation but not with the route's leader pulling every
        # UAV: the agents would refuse the route, so no vehicle is touched
        listener.publish(GainsSetting(k1=0.05, k2=1.3, sigma_s=0.5))
        assert heard.get(timeout=10).KIND == "gains"
        refused = gs(*upload)
        assert refused.returncode == 2
        assert "route refused, nothing uploaded: UAV 1 would refuse it: gains are unstable" in refused.stderr
        after = flown(urls, {1, 2})
        assert after.keys() == before.keys() and all(differences(before[i], after[i]) == [] for i in before)

        listener.publish(GainsSetting(k1=0.4, k2=0.39, sigma_s=0.5))
        assert heard.get(timeout=10).KIND == "gains"
        done = gs(*upload)
        assert done.returncode == 0, done.stderr
        assert "route: 3 waypoints at 6 m/s; running on 3/3 UAVs" in done.stdout  # the agents applied it
        route = heard.get(timeout=10)
        assert route.KIND == "route"
        mission = parse_mission(WPL)
        assert np.allclose(route.waypoints_ned_m, route_ned(mission, HOME)) and route.speed_mps == 6.0
        got = flown(urls, {1, 2})
        for uav_id in (1, 2, 3):
            want = list(offset_copy(mission, OFFSETS[uav_id - 1], HOME).items)
            assert differences(want, got[uav_id]) == [], uav_id

        paused = gs("mission", "pause", "--zenoh", router.endpoint, "--swarm", SWARM, "--ids", "2")
        assert paused.returncode == 0, paused.stderr
        assert "running on 1/1 UAVs" in paused.stdout
        flight = heard.get(timeout=10)
        assert (flight.KIND, flight.action, flight.ids) == ("flight", "pause", (2,))
    finally:
        listener.close()
        feed.close()
        router.close()


def test_signed_vehicles_take_missions_only_from_a_key_holder(tmp_path):
    from agent.vehicle.mission import download
    from groundstation.vehicle_link import VehicleLink

    key = bytes(range(7, 39))
    key_file = _write_bytes(tmp_path / "uav.key", key)
    path = _write(tmp_path / "route.waypoints", WPL)
    with SimVehicles(2, "ardupilot", sysid=1, signing_key_file=key_file) as signed:
        refused = gs("mission", "upload", str(path), "--vehicles", ",".join(signed.urls), "--formation", "line",
                     "--origin", ORIGIN_ARG, "--timeout", "20")
        assert refused.returncode == 1  # unsigned: the vehicles do not answer, nothing is uploaded
        assert "nothing uploaded" in refused.stderr
        # a vehicle that requires signing ignores an unsigned client altogether (or, if it
        # streams to it, refuses its requests): either way the client is told why
        assert refused.stdout.count("--signing-key") == 2
        accepted = gs("mission", "upload", str(path), "--vehicles", ",".join(signed.urls), "--formation", "line",
                      "--origin", ORIGIN_ARG, "--signing-key", str(key_file))
        assert accepted.returncode == 0, accepted.stderr

        async def read_back(url):
            async with VehicleLink(url, signing_key=key) as link:
                await link.wait_heartbeat(10)
                return flown_items(await download(link), True)

        expected = parse_mission(WPL)
        offsets = make_shape("line", 2, 10.0)
        for uav_id, url in zip(signed.sysids, signed.urls):
            got = asyncio.run(read_back(url))
            assert differences(list(offset_copy(expected, offsets[uav_id - 1], HOME).items), got) == []


def _write_bytes(path, data: bytes):
    path.write_bytes(data)
    return path
