"""A minimal MAVLink endpoint for link tests: pymavlink framing over a real UDP socket."""

from __future__ import annotations

import asyncio
import socket

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Frames:
    """Packs frames as a given system would; optionally signed."""

    def __init__(self, sysid: int = 1, compid: int = 1, key: bytes | None = None, timestamp: int = 1) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = timestamp

    def pack(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def heartbeat(self, autopilot: int = 3, custom_mode: int = 0) -> bytes:
        return self.pack(self.mav.heartbeat_encode(2, autopilot, 1, custom_mode, 4))


class UdpPeer(asyncio.DatagramProtocol):
    """Collects decoded messages and the address they came from."""

    def __init__(self, key: bytes | None = None) -> None:
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        if key is not None:
            self.parser.signing.secret_key = key
        self.received: list = []
        self.addrs: list = []
        self.raw: list[bytes] = []
        self.arrived = asyncio.Event()
        self.transport = None

    @classmethod
    async def open(cls, port: int = 0, key: bytes | None = None) -> "UdpPeer":
        loop = asyncio.get_running_loop()
        peer = cls(key)
        await loop.create_datagram_endpoint(lambda: peer, local_addr=("127.0.0.1", port))
        return peer

    def connection_made(self, transport) -> None:
        self.transport = transport

    @property
    def port(self) -> int:
        return self.transport.get_extra_info("sockname")[1]

    def datagram_received(self, data, addr) -> None:
        self.raw.append(data)
        for msg in self.parser.parse_buffer(data) or []:
            self.received.append(msg)
            self.addrs.append(addr)
        self.arrived.set()

    async def wait_for(self, msg_type: str, timeout_s: float = 5.0):
        async def _wait():
            while True:
                for msg in self.received:
                    if msg.get_type() == msg_type:
                        return msg
                self.arrived.clear()
                await self.arrived.wait()
        return await asyncio.wait_for(_wait(), timeout_s)

    def close(self) -> None:
        self.transport.close()
