"""The web view's server (groundstation.web.server) over real HTTP on loopback: the page and
its assets from the package, the frame stream to several viewers, and who may send commands."""

from __future__ import annotations

import argparse
import asyncio
import json

import pytest
from aiohttp.test_utils import TestClient, TestServer

from groundstation.web.server import WebServer, is_loopback

BUS_ARGS = argparse.Namespace(zenoh="tcp/127.0.0.1:1", swarm="default")  # never reached here


def serve(check, **kw):
    """Run ``check(client, server)`` against a WebServer on a free loopback port."""
    async def main():
        server = WebServer(**kw)
        async with TestClient(TestServer(server.app(), host="127.0.0.1")) as client:
            ticks = asyncio.create_task(server.run_ticks())
            try:
                await check(client, server)
            finally:
                server.close()
                ticks.cancel()
    asyncio.run(main())


def live(host="127.0.0.1", token=None):
    count = iter(range(1_000_000))
    return dict(host=host, token=token, bus_args=BUS_ARGS,
                frame=lambda now_s: {"type": "frame", "n": next(count)},
                snapshot=lambda: {"type": "snapshot", "history": []})


def test_loopback():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.0.0.2") and not is_loopback("example.org")


def test_page_assets_and_info():
    async def check(client, _server):
        page = await client.get("/")
        assert page.status == 200 and "/static/app.js" in await page.text()
        for name, kind in (("app.js", "text/javascript"), ("style.css", "text/css")):
            asset = await client.get(f"/static/{name}")
            assert asset.status == 200 and asset.content_type == kind
        assert (await client.get("/static/view.py")).status == 404  # only the page's files
        assert (await client.get("/api/replay")).status == 404  # live, not a replay
        info = await (await client.get("/api/info")).json()
        assert info == {"mode": "live", "controls": True, "token_required": False, "takeoff_alt_m": 10.0}
    serve(check, **live())


def test_every_viewer_gets_the_snapshot_then_new_frames():
    async def read_events(client, count):
        resp = await client.get("/api/frames")
        assert resp.headers["Content-Type"] == "text/event-stream"
        events = []
        while len(events) < count:
            line = (await resp.content.readline()).decode()
            if line.startswith("data: "):
                events.append(json.loads(line[6:]))
        resp.close()
        return events

    async def check(client, _server):
        a, b = await asyncio.gather(*(read_events(client, 4) for _ in range(2)))
        for events in (a, b):
            assert events[0]["type"] == "snapshot"
            numbers = [e["n"] for e in events[1:]]
            assert numbers == sorted(set(numbers))  # newer frames only, never one twice
    serve(check, **live())


async def post(client, body, headers=None, raw=None):
    resp = await client.post("/api/command", data=raw if raw is not None else json.dumps(body),
                             headers={"Content-Type": "application/json", **(headers or {})})
    return resp.status, (await resp.json())["lines"][0]


def test_commands_beyond_loopback_need_a_token():
    async def check(client, _server):
        info = await (await client.get("/api/info")).json()
        assert info["controls"] is False
        status, why = await post(client, {"action": "land"})
        assert status == 403 and "without --token" in why
    serve(check, **live(host="0.0.0.0"))


def test_a_token_and_the_pages_own_origin():
    async def check(client, _server):
        status, why = await post(client, {"action": "land"})
        assert status == 403 and "token" in why
        status, why = await post(client, {"action": "land"}, {"X-Swarm-Token": "wrong"})
        assert status == 403 and "token" in why
        ok = {"X-Swarm-Token": "s3cret"}
        status, why = await post(client, {"action": "land"}, {**ok, "Origin": "http://evil.example"})
        assert status == 403 and "another site" in why
        # the token passes: what follows is the command's own checks, before any bus
        status, why = await post(client, {"action": "selfdestruct"}, ok)
        assert status == 400 and "unknown action" in why
        status, why = await post(client, {"action": "formation", "shape": "/etc/passwd"}, ok)
        assert status == 400 and "shape name" in why
        status, why = await post(client, {"action": "takeoff", "alt_m": "high"}, ok)
        assert status == 400 and "alt_m" in why
        status, why = await post(client, None, ok, raw="{not json")
        assert status == 400 and "not JSON" in why
        status, why = await post(client, None, ok, raw="[1, 2]")
        assert status == 400 and "object" in why
    serve(check, **live(host="0.0.0.0", token="s3cret"))


def test_a_command_must_be_json():
    async def check(client, _server):
        resp = await client.post("/api/command", data="action=land",
                                 headers={"Content-Type": "application/x-www-form-urlencoded"})
        assert resp.status == 403 and "JSON" in (await resp.json())["lines"][0]
    serve(check, **live())


def test_a_replay_takes_no_commands():
    async def check(client, _server):
        doc = await (await client.get("/api/replay")).json()
        assert doc["frames"] == []
        assert (await client.get("/api/frames")).status == 404
        status, why = await post(client, {"action": "land"})
        assert status == 403 and "replay" in why
    serve(check, host="127.0.0.1", token=None, replay={"type": "replay", "frames": [], "history": []})


@pytest.mark.parametrize("listen", ["nohost", ":80", "127.0.0.1:http", "127.0.0.1:70000"])
def test_bad_listen_is_refused(listen):
    from groundstation.commands.web import parse_listen
    from groundstation.errors import GroundStationError

    with pytest.raises(GroundStationError, match="HOST:PORT"):
        parse_listen(listen)
