"""The peers a vehicle answers: every address that sent a datagram recently.

Like ArduPilot's UDP server port, but a peer that stays quiet for ``timeout_s`` (wall clock)
is forgotten, so a vehicle does not stream to clients that went away; only valid MAVLink
makes a peer (see ``SimVehicle.handle_datagram``). Permanent peers (the
``--gcs`` target) are never forgotten. Each peer has its own parser, so a broken datagram
from one can never mix with another's bytes.

At most MAX_CLIENTS peers at once: valid frames from thousands of source ports (a flood; a
spoofed address needs no reply to send one) would otherwise each be a parser kept and a copy
of every stream sent for CLIENT_TIMEOUT_S. When the table is full a new address is refused,
not a known one evicted: the peers already flying the vehicle keep their link.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

Address = tuple[str, int]
CLIENT_TIMEOUT_S = 10.0
MAX_CLIENTS = 16  # an agent, a ground station, a recorder, a GCS or two, with room to spare


@dataclass
class Client:
    address: Address
    parser: Any
    last_heard_s: float
    permanent: bool = False


class ClientTable:
    def __init__(self, timeout_s: float = CLIENT_TIMEOUT_S, max_clients: int = MAX_CLIENTS) -> None:
        self.timeout_s = timeout_s
        self.max_clients = max_clients
        self._clients: dict[Address, Client] = {}

    def __len__(self) -> int:
        return len(self._clients)

    def get(self, address: Address) -> Client | None:
        return self._clients.get(address)

    def add(self, client: Client) -> Client | None:
        """Add (or replace) ``client``; None, and nothing added, when the table is full."""
        if client.address not in self._clients and len(self._clients) >= self.max_clients:
            return None
        self._clients[client.address] = client
        return client

    def addresses(self) -> list[Address]:
        return list(self._clients)

    def expire(self, now_s: float) -> list[Address]:
        """Forget peers quiet for longer than the timeout; returns the forgotten addresses."""
        gone = [a for a, c in self._clients.items()
                if not c.permanent and now_s - c.last_heard_s > self.timeout_s]
        for address in gone:
            del self._clients[address]
        return gone
