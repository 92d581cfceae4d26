"""``swarm-agent --ids`` and its ``--vehicle`` URLs: what a co-hosting command line means, and
the clear errors (exit 2) for what it cannot mean."""

from __future__ import annotations

import subprocess

import pytest

from agent.command_line import parse_uav_ids
from agent.vehicle.errors import LinkUrlError
from agent.vehicle.urls import vehicle_urls
from tests import processes


@pytest.mark.parametrize("text, ids", [
    ("1-5", (1, 2, 3, 4, 5)),
    ("1,3,5-9", (1, 3, 5, 6, 7, 8, 9)),
    ("7", (7,)),
    (" 9, 2 ,4-4", (2, 4, 9)),
    ("250-254", (250, 251, 252, 253, 254)),
])
def test_id_lists(text, ids):
    assert parse_uav_ids(text) == ids


@pytest.mark.parametrize("text, reason", [
    ("", "expected ids and ranges"),
    ("1-", "expected ids and ranges"),
    ("a-3", "expected ids and ranges"),
    ("5-2", "runs backwards"),
    ("0-3", "1..254"),
    ("250-255", "1..254"),
    ("1-3,2", "2 given twice"),
])
def test_bad_id_lists_say_why(text, reason):
    with pytest.raises(ValueError, match=reason):
        parse_uav_ids(text)


def test_one_url_per_uav_in_id_order():
    urls = ["udpout://127.0.0.1:40001", "udpout://127.0.0.1:40007,udpin://0.0.0.0:14542"]
    assert vehicle_urls(urls, (1, 2, 3)) == (
        "udpout://127.0.0.1:40001", "udpout://127.0.0.1:40007", "udpin://0.0.0.0:14542")


def test_one_url_is_the_first_uavs_and_the_others_follow_ten_ports_apart():
    # simvehicle --count 11's layout (and ArduPilot SITL's 5760 + 10 i): by id, gaps included
    assert vehicle_urls(["udpout://127.0.0.1:14590"], (4, 5, 7)) == (
        "udpout://127.0.0.1:14590", "udpout://127.0.0.1:14600", "udpout://127.0.0.1:14620")
    assert vehicle_urls(["tcp://127.0.0.1:5760"], (1, 2)) == ("tcp://127.0.0.1:5760", "tcp://127.0.0.1:5770")
    assert vehicle_urls(["serial:///dev/ttyACM0:57600"], (3,)) == ("serial:///dev/ttyACM0:57600",)


@pytest.mark.parametrize("urls, ids, reason", [
    (["udpout://127.0.0.1:1", "udpout://127.0.0.1:2"], (1, 2, 3), "2 vehicle URLs for 3 UAVs"),
    (["serial:///dev/ttyACM0:57600"], (1, 2), "a serial device serves one vehicle"),
    (["udpout://127.0.0.1:65530"], (1, 2), "past 65535"),
    (["udpout://127.0.0.1"], (1, 2), "port"),
    (["udpout://127.0.0.1:1,nope"], (1, 2), "needs a scheme"),
])
def test_bad_vehicle_urls_say_why(urls, ids, reason):
    with pytest.raises(LinkUrlError, match=reason):
        vehicle_urls(urls, ids)


@pytest.mark.parametrize("args, reason", [
    (["--ids", "1-3,2", "--vehicle", "udpout://127.0.0.1:9"], "2 given twice"),
    (["--ids", "1-3", "--vehicle", "udpout://127.0.0.1:9", "--vehicle", "udpout://127.0.0.1:19"],
     "2 vehicle URLs for 3 UAVs"),
    (["--id", "1", "--ids", "2", "--vehicle", "udpout://127.0.0.1:9"], "not allowed with"),
    (["--vehicle", "udpout://127.0.0.1:9"], "one of the arguments --id --ids is required"),
    # a key per vehicle: each UAV's path is read (the first one missing says so)
    (["--ids", "1-2", "--vehicle", "udpout://127.0.0.1:9", "--signing-key", "/nonexistent/uav-{sysid}.key"],
     "cannot read signing key /nonexistent/uav-1.key"),
])
def test_swarm_agent_refuses_what_it_cannot_host(args, reason):
    done = subprocess.run([processes.console_script("swarm-agent"), *args, "--zenoh", "tcp/127.0.0.1:9"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and reason in done.stderr, done.stderr
