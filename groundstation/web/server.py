"""The web view's HTTP server: the page, its live frames, its replay, its buttons.

Why aiohttp: one small, long-maintained library (aio-libs, releases for every Python) that
is both the HTTP server and an asyncio program, so the page's frames come from the same
event loop the bus delivers to (``SwarmBus(loop=...)``), with no second framework (an ASGI
app would need a server such as uvicorn besides). The frames go out as server-sent events:
the page only listens (the browser reconnects by itself), and its few commands are plain
POSTs.

Routes: ``/`` the page, ``/static/*`` its script and style (package data, nothing from a
CDN), ``/api/info`` (live or replay, whether the buttons work), ``/api/frames`` (SSE: a
snapshot, then a frame at every tick), ``/api/replay`` (a recording's frames),
``POST /api/command`` (the buttons).

Each viewer's stream takes the newest frame when it is ready for one: a slow viewer skips
frames and never holds up the others, the bus or the swarm. A frame is encoded once per
tick, whatever the number of viewers.

The buttons go through the CLI's own code (``send_flight``, ``send_formation``: the same
checks and the same wait for every agent to run it), in a worker thread with its own
short-lived bus session, like a CLI command. They work only when the server listens on
loopback or was given a token (``--token``, then every command must carry it); a command
must come as JSON from the page's own origin, so another site open in the same browser
cannot post one.
"""

from __future__ import annotations

import argparse
import asyncio
import hmac
import ipaddress
import json
import time
from importlib import resources
from typing import Callable

from aiohttp import web

from groundstation.errors import GroundStationError

FRAME_PERIOD_S = 0.2  # 5 Hz
COMMAND_TIMEOUT_S = 15.0
FLIGHT_BUTTONS = ("takeoff", "start", "hold", "land")
TAKEOFF_ALT_M = 10.0
STATIC = ("index.html", "app.js", "style.css")
_TYPES = {"html": "text/html", "js": "text/javascript", "css": "text/css"}


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _static(name: str) -> bytes:
    return resources.files("groundstation.web").joinpath("static", name).read_bytes()


class CommandError(GroundStationError, ValueError):
    """A button's request that cannot be sent (bad fields); the page shows why."""


def run_command(bus_args: argparse.Namespace, body: dict) -> tuple[bool, list[str]]:
    """One button's command, through the CLI's code, on a bus session of its own: whether
    every agent runs it, and the lines the CLI would print. Blocking (a worker thread)."""
    from groundstation.commands.flight import flight_setting, send_flight
    from groundstation.commands.formation import send_formation
    from groundstation.swarm_control import describe, swarm_control

    action = body.get("action")
    if action in FLIGHT_BUTTONS:
        alt = body.get("alt_m", TAKEOFF_ALT_M)
        if action == "takeoff" and (isinstance(alt, bool) or not isinstance(alt, (int, float))):
            raise CommandError(f"alt_m must be a number, got {alt!r}")
        setting = flight_setting(action, alt_m=float(alt) if action == "takeoff" else None)
        with swarm_control(bus_args) as swarm:
            applied, what = send_flight(swarm, setting, timeout_s=COMMAND_TIMEOUT_S)
        return applied.exit_code == 0, describe(applied, what)
    if action == "formation":
        shape = body.get("shape")
        spacing = body.get("spacing_m", 4.0)
        if not isinstance(shape, str) or "/" in shape or shape.lower().endswith((".json", ".csv")):
            raise CommandError(f"shape must be a shape name, got {shape!r}")  # no server files
        if isinstance(spacing, bool) or not isinstance(spacing, (int, float)):
            raise CommandError(f"spacing_m must be a number, got {spacing!r}")
        with swarm_control(bus_args) as swarm:
            applied, what = send_formation(swarm, shape, spacing_m=float(spacing),
                                           timeout_s=COMMAND_TIMEOUT_S)
        return applied.exit_code == 0, describe(applied, what)
    raise CommandError(f"unknown action {action!r}: one of {', '.join(FLIGHT_BUTTONS)}, formation")


class WebServer:
    """The aiohttp application around a frame source (live) or a replay document."""

    def __init__(self, *, host: str, token: str | None, bus_args: argparse.Namespace | None = None,
                 frame: Callable[[float], dict] | None = None, snapshot: Callable[[], dict] | None = None,
                 replay: dict | None = None) -> None:
        self.host = host
        self.token = token
        self.bus_args = bus_args
        self._frame = frame
        self._snapshot = snapshot
        self._replay = None if replay is None else json.dumps(replay, separators=(",", ":")).encode()
        self.controls = replay is None and bus_args is not None and (is_loopback(host) or bool(token))
        self._latest = b""
        self._tick = asyncio.Event()
        self._closing = False
        self.frames_sent = 0
        self.viewers = 0

    def app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self._page)
        app.router.add_get("/static/{name}", self._asset)
        app.router.add_get("/api/info", self._info)
        app.router.add_get("/api/frames", self._frames)
        app.router.add_get("/api/replay", self._replay_doc)
        app.router.add_post("/api/command", self._command)
        return app

    # --- the live frames ------------------------------------------------------------

    async def run_ticks(self) -> None:
        """Make a frame every FRAME_PERIOD_S and wake the viewers' streams."""
        if self._frame is None:
            return
        next_s = time.monotonic()
        while not self._closing:
            frame = self._frame(time.time())
            self._latest = b"data: " + json.dumps(frame, separators=(",", ":")).encode() + b"\n\n"
            tick, self._tick = self._tick, asyncio.Event()
            tick.set()
            next_s += FRAME_PERIOD_S
            await asyncio.sleep(max(0.0, next_s - time.monotonic()))

    def close(self) -> None:
        """End the viewers' streams (before the runner's cleanup waits for them)."""
        self._closing = True
        self._tick.set()

    async def _frames(self, request: web.Request) -> web.StreamResponse:
        if self._frame is None:
            raise web.HTTPNotFound(text="a replay has no live frames: GET /api/replay")
        resp = web.StreamResponse(headers={"Content-Type": "text/event-stream",
                                           "Cache-Control": "no-store"})
        await resp.prepare(request)
        self.viewers += 1
        try:
            snapshot = json.dumps(self._snapshot(), separators=(",", ":")).encode()
            await resp.write(b"data: " + snapshot + b"\n\n")
            while not self._closing:
                await self._tick.wait()
                if self._closing:
                    break
                await resp.write(self._latest)  # the newest: a slow viewer skips frames
                self.frames_sent += 1
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        finally:
            self.viewers -= 1
        return resp

    # --- page, assets, info, replay ---------------------------------------------------

    async def _page(self, _request: web.Request) -> web.Response:
        return web.Response(body=_static("index.html"), content_type="text/html")

    async def _asset(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        return web.Response(body=_static(name), content_type=_TYPES[name.rsplit(".", 1)[1]])

    async def _info(self, _request: web.Request) -> web.Response:
        return web.json_response({"mode": "replay" if self._replay is not None else "live",
                                  "controls": self.controls, "token_required": bool(self.token),
                                  "takeoff_alt_m": TAKEOFF_ALT_M})

    async def _replay_doc(self, _request: web.Request) -> web.Response:
        if self._replay is None:
            raise web.HTTPNotFound(text="not a replay: the live frames are at /api/frames")
        return web.Response(body=self._replay, content_type="application/json")

    # --- buttons --------------------------------------------------------------------

    def _refusal(self, request: web.Request) -> str | None:
        if not self.controls:
            return ("commands are off: this view listens beyond loopback without --token"
                    if self._replay is None else "a replay takes no commands")
        if request.content_type != "application/json":
            return "a command is a JSON body (Content-Type: application/json)"
        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1] != request.host:
            return f"a command from another site ({origin}) is refused"
        if self.token and not hmac.compare_digest(request.headers.get("X-Swarm-Token", ""), self.token):
            return "a command needs this view's token (open the URL with ?token=...)"
        return None

    async def _command(self, request: web.Request) -> web.Response:
        reason = self._refusal(request)
        if reason is not None:
            return web.json_response({"ok": False, "lines": [reason]}, status=403)
        try:
            body = await request.json()
        except ValueError:
            return web.json_response({"ok": False, "lines": ["the body is not JSON"]}, status=400)
        if not isinstance(body, dict):
            return web.json_response({"ok": False, "lines": ["the body must be a JSON object"]}, status=400)
        try:
            ok, lines = await asyncio.to_thread(run_command, self.bus_args, body)
        except GroundStationError as exc:
            return web.json_response({"ok": False, "lines": [str(exc)]}, status=400)
        return web.json_response({"ok": ok, "lines": lines})
