"""`groundstation record` against real simvehicles and a real Zenoh bus."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink import mavutil

from agent.maths.metrics import aggregation_coefficient
from groundstation.recording import read_tlog
from tests.groundstation.simvehicles import SimVehicles
from tests.groundstation.swarm_feed import CENTRE_NE, OFFSETS, SWARM, Router, SwarmFeed

pytestmark = pytest.mark.e2e


def record_argv(out, urls, *extra) -> list[str]:
    return [sys.executable, "-m", "groundstation.cli", "record", "--out", str(out), "--vehicles", ",".join(urls), *extra]


def _messages(path):
    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while (msg := conn.recv_match()) is not None:
            out.append(msg)
    finally:
        conn.close()
    return out


def test_record_writes_a_tlog_per_vehicle_and_the_swarm_log(tmp_path):
    router = Router()
    feed = SwarmFeed(router.endpoint)
    try:
        with SimVehicles(2, "ardupilot", sysid=1) as apm, SimVehicles(1, "px4", sysid=3) as px4:
            out = tmp_path / "rec"
            started = time.time()
            done = subprocess.run(record_argv(out, apm.urls + px4.urls, "--duration", "5", "--zenoh",
                                              router.endpoint, "--swarm", SWARM),
                                  capture_output=True, text=True, timeout=120)
            stopped = time.time()
    finally:
        feed.close()
        router.close()
    assert done.returncode == 0, done.stderr
    assert "recording 3 vehicle(s) into" in done.stderr  # the launcher waits for this line

    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(v["sysid"] for v in manifest["vehicles"]) == [1, 2, 3]
    assert manifest["swarm"] == SWARM
    assert manifest["origin"] == [feed.origin.lat_deg, feed.origin.lon_deg, feed.origin.alt_m]  # from the bus
    for uav_id in (1, 2, 3):
        msgs = _messages(out / f"uav-{uav_id}.tlog")
        kinds = {m.get_type() for m in msgs}
        assert {"HEARTBEAT", "GLOBAL_POSITION_INT"} <= kinds
        assert {m.get_srcSystem() for m in msgs} == {uav_id}
        stamps = [m._timestamp for m in msgs]
        assert stamps == sorted(stamps) and started - 1 <= stamps[0] and stamps[-1] <= stopped + 1
        autopilot = 3 if uav_id < 3 else 12  # ArduPilot / PX4 as the heartbeat says
        assert {m.autopilot for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1} == {autopilot}

    lines = [json.loads(line) for line in (out / "swarm.jsonl").read_text().splitlines()]
    states = [r for r in lines if r.get("payload", {}).get("type") == "state"]
    assert {r["payload"]["id"] for r in states} == {1, 2, 3}
    assert all(r["key"] == f"swarm/{SWARM}/uav/{r['payload']['id']}/state" for r in states)
    assert any(r.get("payload", {}).get("type") == "formation" for r in lines)  # fetched when it began
    metrics = [r["metrics"] for r in lines if "metrics" in r]
    assert len(metrics) >= 2
    x = np.add(CENTRE_NE, OFFSETS)
    for m in metrics:
        assert m["ids"] == [1, 2, 3]
        assert m["formation_error_m"] == pytest.approx(0.0, abs=1e-9)  # they hold the shape exactly
        assert m["aggregation_C"] == pytest.approx(aggregation_coefficient(x))
        closest = min(math.dist(a, b) for i, a in enumerate(x) for b in x[i + 1:])
        assert m["min_separation_m"] == pytest.approx(closest)


def test_a_killed_recorder_leaves_tlogs_that_end_on_a_whole_record(tmp_path):
    with SimVehicles(1, "ardupilot", sysid=4) as apm:
        out = tmp_path / "rec"
        proc = subprocess.Popen(record_argv(out, apm.urls), stderr=subprocess.PIPE, text=True)
        try:
            for line in proc.stderr:
                if line.startswith("frames so far"):  # five seconds in, frames are flowing
                    break
            proc.send_signal(signal.SIGKILL)
        finally:
            proc.kill()
            proc.wait(timeout=30)
            proc.stderr.close()
    path = out / "uav-4.tlog"
    records = list(read_tlog(path))
    assert len(records) > 50
    # every byte of the file belongs to a complete record
    assert sum(8 + len(msg.get_msgbuf()) for _t, msg in records) == path.stat().st_size
    assert len(_messages(path)) == len(records)


def test_a_link_that_stops_keeping_messages_still_hands_every_frame_over():
    import asyncio

    from groundstation.vehicle_link import VehicleLink

    async def run(url: str) -> tuple[int, int, object]:
        frames: list[bytes] = []
        async with VehicleLink(url, on_frame=frames.append) as link:
            await link.wait_heartbeat(30)
            link.stop_keeping()  # what the recorder does once a vehicle is found
            before = len(frames)
            kept = await link.recv(lambda m: True, 3.0)  # heartbeats at 1 Hz go on arriving
            return before, len(frames), kept

    with SimVehicles(1, "ardupilot", sysid=6) as apm:
        before, after, kept = asyncio.run(run(apm.urls[0]))
    assert kept is None and after > before
