"""A MAVLink 2 link over one transport: framing, optional signing, dispatch by message type.

The link speaks MAVLink 2 through pymavlink's generated v20 ``ardupilotmega`` dialect
(a superset of ``common``), driven directly over our own sockets: no ``mavutil``, no
environment switches. Malformed frames, frames with bad or missing signatures and
handlers that raise are counted and logged; none of them stops the link.
"""

from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.vehicle.errors import VehicleError
from agent.vehicle.transports import Transport, UdpInTransport, UdpOutTransport, make_transport
from agent.vehicle.urls import LinkUrl, parse_url

log = logging.getLogger(__name__)

MAV_COMP_ID_ONBOARD_COMPUTER = 191
DEFAULT_SOURCE_SYSTEM = 245  # MAVSDK's and QGC's companion/GCS convention; not a vehicle sysid
SIGNATURE_LEN = 6  # bytes of a MAVLink 2 signature's hash
SIGNING_EPOCH_S = 1420070400  # MAVLink signing timestamps count 10 us units since 2015-01-01
SIGNING_KEY_BYTES = 32

Handler = Callable[[object], None]


@dataclass(frozen=True)
class LinkStats:
    """Counters of one link since it was opened."""

    frames_in: int
    frames_out: int
    bad_frames: int  # framing, CRC or length errors, and datagrams ending mid-frame
    refused_signature: int  # unsigned or wrongly signed frames while signing is required
    unknown_frames: int  # valid frames of messages outside the dialect
    send_dropped: int  # frames the transport could not send (no peer, link down)
    handler_errors: int
    reconnects: int


class MavlinkLink:
    """One MAVLink 2 connection given by a URL (see :mod:`agent.vehicle.urls`).

    ``signing_key`` (32 bytes) signs every outgoing frame and refuses every incoming frame
    that is not signed with it. ``peer_filter`` decides which valid frames may teach a
    ``udpin`` link where the vehicle is (defaults to any valid frame).
    """

    def __init__(
        self,
        url: str | LinkUrl,
        *,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
    ) -> None:
        self.url = url if isinstance(url, LinkUrl) else parse_url(url)
        if not (1 <= source_system <= 255 and 0 <= source_component <= 255):
            raise ValueError("source_system must be 1..255 and source_component 0..255")
        self.mav = VerifyingMAVLink(_Writer(self), srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True  # bad bytes become BAD_DATA messages, never exceptions
        if signing_key is not None:
            _setup_signing(self.mav, signing_key, signing_link_id)
        self.signing = signing_key is not None
        self.peer_filter: Callable[[object], bool] | None = None
        self._transport: Transport = make_transport(self.url, self._on_data)
        self._last_send_ok = False
        self._datagrams = isinstance(self._transport, (UdpInTransport, UdpOutTransport))
        self._handlers: dict[str, list[Handler]] = {}
        self._listeners: list[Handler] = []
        self._counts = dict(frames_in=0, frames_out=0, bad_frames=0, refused_signature=0,
                            unknown_frames=0, send_dropped=0, handler_errors=0)

    # -- lifecycle -----------------------------------------------------------------------

    async def open(self) -> None:
        await self._transport.open()

    async def close(self) -> None:
        await self._transport.close()

    async def __aenter__(self) -> "MavlinkLink":
        await self.open()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    @property
    def transport(self) -> Transport:
        return self._transport

    @property
    def connected(self) -> bool:
        return self._transport.connected

    # -- sending -------------------------------------------------------------------------

    def send(self, msg) -> bool:
        """Pack and send one message (e.g. ``link.mav.heartbeat_encode(...)``)."""
        self.mav.send(msg)
        return self._last_send_ok

    def _write(self, data: bytes) -> None:
        self._last_send_ok = self._transport.send(data)
        self._counts["frames_out" if self._last_send_ok else "send_dropped"] += 1

    # -- receiving -----------------------------------------------------------------------

    def add_handler(self, msg_type: str, handler: Handler) -> Callable[[], None]:
        """Call ``handler(msg)`` for every valid message of ``msg_type``; returns a remover."""
        self._handlers.setdefault(msg_type, []).append(handler)
        return lambda: self._remove(self._handlers.get(msg_type, []), handler)

    def add_listener(self, handler: Handler) -> Callable[[], None]:
        """Call ``handler(msg)`` for every valid message; returns a remover."""
        self._listeners.append(handler)
        return lambda: self._remove(self._listeners, handler)

    @staticmethod
    def _remove(handlers: list[Handler], handler: Handler) -> None:
        if handler in handlers:
            handlers.remove(handler)

    def _on_data(self, data: bytes, source: object) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # robust parsing should not raise; a parser bug must not kill the link
            log.exception("MAVLink parser failed on %d bytes", len(data))
            msgs = []
            self._counts["bad_frames"] += 1
        if self._datagrams and self.mav.buf_len() > 0:
            # A datagram carries whole frames; a tail would swallow the next datagram's frames.
            self._counts["bad_frames"] += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        good_source = False
        for msg in msgs:
            msg_type = msg.get_type()
            if msg_type == "BAD_DATA":
                key = "refused_signature" if "signature" in str(msg.reason).lower() else "bad_frames"
                self._counts[key] += 1
                continue
            if msg_type.startswith("UNKNOWN_"):
                self._counts["unknown_frames"] += 1
                continue
            self._counts["frames_in"] += 1
            if not good_source and (self.peer_filter is None or self.peer_filter(msg)):
                good_source = True
            self._dispatch(msg, msg_type)
        if good_source:
            self._transport.accept_source(source)

    def _dispatch(self, msg, msg_type: str) -> None:
        for handler in (*self._listeners, *self._handlers.get(msg_type, ())):
            try:
                handler(msg)
            except Exception:
                self._counts["handler_errors"] += 1
                log.exception("handler for %s failed", msg_type)

    def stats(self) -> LinkStats:
        return LinkStats(**self._counts, reconnects=self._transport.reconnects)


def signing_timestamp() -> int:
    """Now as a MAVLink signing timestamp."""
    return int(max(0.0, time.time() - SIGNING_EPOCH_S) * 100_000)


class ClockedMAVLink(mavlink2.MAVLink):
    """pymavlink's encoder with its signing timestamp kept at least at real time.

    pymavlink only adds one per signed frame, so a long-running sender falls behind the
    clock, and a peer that starts later refuses its stream as a replay ("bad new stream":
    more than a minute older than the peer's own clock). ArduPilot keeps it at real time too.
    """

    def send(self, mavmsg, force_mavlink1=False):
        if self.signing.sign_outgoing:
            self.signing.timestamp = max(self.signing.timestamp, signing_timestamp())
        super().send(mavmsg, force_mavlink1=force_mavlink1)


class VerifyingMAVLink(ClockedMAVLink):
    """pymavlink's parser, with signatures verified before stream timestamps move (the
    agent's links and simvehicle's intake).

    pymavlink 2.4's ``check_signature`` records a new timestamp before it checks the hash,
    so one forged frame with a far-future timestamp would lock out every later genuine
    frame of that stream (docs/security.md). The MAVLink C library checks first; so do we.
    """

    def check_signature(self, msgbuf, srcSystem, srcComponent) -> bool:
        digest = hashlib.sha256(self.signing.secret_key + bytes(msgbuf[:-SIGNATURE_LEN])).digest()
        if digest[:SIGNATURE_LEN] != bytes(msgbuf[-SIGNATURE_LEN:]):
            return False
        return super().check_signature(msgbuf, srcSystem, srcComponent)


class _Writer:
    """The file object pymavlink writes packed frames to."""

    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def write(self, data: bytes) -> None:
        self._link._write(data)


def _setup_signing(mav, key: bytes, link_id: int) -> None:
    if not isinstance(key, (bytes, bytearray)) or len(key) != SIGNING_KEY_BYTES:
        raise ValueError(f"a MAVLink 2 signing key is exactly {SIGNING_KEY_BYTES} bytes")
    mav.signing.secret_key = bytes(key)
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = None  # unsigned frames are refused, none excepted
    mav.signing.link_id = link_id
    mav.signing.timestamp = signing_timestamp()


def load_signing_key(path: str | Path) -> bytes:
    """A signing key file: 32 raw bytes (docs/security.md), or 64 hex digits as simvehicle
    also accepts."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise VehicleError(f"cannot read signing key {path}: {exc.strerror}") from exc
    text = data.strip()
    if len(text) == 2 * SIGNING_KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == SIGNING_KEY_BYTES:
        return data
    raise VehicleError(f"signing key {path}: expected {SIGNING_KEY_BYTES} raw bytes or "
                       f"{2 * SIGNING_KEY_BYTES} hex digits, found {len(data)} bytes")
