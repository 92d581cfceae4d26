"""Vehicle connection URLs: udpout://, udpin://, tcp://, serial://.

``udpout://HOST:PORT``  we send first and the vehicle answers the address we send from
                        (simvehicle, ArduPilot SITL's ``--out``, MAVProxy outputs).
``udpin://HOST:PORT``   we bind and listen; the vehicle sends first and we answer whoever
                        sent the last valid frame (PX4's offboard link on 14540+i).
``tcp://HOST:PORT``     stream client (ArduPilot SITL's 5760); reconnects when dropped.
``serial:///dev/ttyACM0:57600``  a tty at a baud rate (termios, no pyserial needed).
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from urllib.parse import urlsplit

from agent.vehicle.errors import LinkUrlError

SCHEMES = ("udpout", "udpin", "tcp", "serial")
DEFAULT_BAUD = 57600


@dataclass(frozen=True)
class LinkUrl:
    """A parsed vehicle URL. ``host``/``port`` for network schemes; ``device``/``baud`` for serial."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def parse_url(url: str) -> LinkUrl:
    """Parse a vehicle URL, raising :class:`LinkUrlError` (a ValueError) with the reason."""
    if not isinstance(url, str) or "://" not in url:
        raise LinkUrlError(f"vehicle URL {url!r} needs a scheme: one of {', '.join(s + '://' for s in SCHEMES)}")
    scheme, rest = url.split("://", 1)
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        raise LinkUrlError(f"vehicle URL {url!r}: unknown scheme {scheme!r}; use one of {', '.join(SCHEMES)}")
    if scheme == "serial":
        return _parse_serial(url, rest)
    parts = urlsplit(f"//{rest}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise LinkUrlError(f"vehicle URL {url!r}: expected {scheme}://HOST:PORT and nothing after it")
    try:
        port = parts.port
    except ValueError as exc:
        raise LinkUrlError(f"vehicle URL {url!r}: bad port ({exc})") from None
    host = parts.hostname or ""
    if not host:
        raise LinkUrlError(f"vehicle URL {url!r}: missing host (e.g. {scheme}://127.0.0.1:14560)")
    if port is None or not 1 <= port <= 65535:
        raise LinkUrlError(f"vehicle URL {url!r}: missing or out-of-range port")
    if scheme in ("udpout", "tcp") and _is_unspecified(host):
        raise LinkUrlError(f"vehicle URL {url!r}: cannot send to the wildcard address {host}")
    return LinkUrl(scheme=scheme, host=host, port=port)


def _parse_serial(url: str, rest: str) -> LinkUrl:
    device, sep, baud_text = rest.rpartition(":")
    if not sep:
        device, baud_text = rest, str(DEFAULT_BAUD)
    if not device.startswith("/"):
        raise LinkUrlError(f"vehicle URL {url!r}: expected serial:///dev/DEVICE[:BAUD]")
    try:
        baud = int(baud_text)
    except ValueError:
        raise LinkUrlError(f"vehicle URL {url!r}: baud rate {baud_text!r} is not a number") from None
    if baud <= 0:
        raise LinkUrlError(f"vehicle URL {url!r}: baud rate must be positive")
    return LinkUrl(scheme="serial", device=device, baud=baud)


def _is_unspecified(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False


#: Ports apart of consecutive UAVs' links when one URL is given for several (vehicle_urls):
#: simvehicle's instances and ArduPilot SITL's (``-I i``: TCP 5760 + 10 i) lie this far apart.
PORT_STEP = 10


def vehicle_urls(urls: list[str], ids: tuple[int, ...]) -> tuple[str, ...]:
    """Each UAV's vehicle URL, in ``ids`` order, from ``swarm-agent``'s ``--vehicle``s.

    One URL per UAV (``--vehicle`` repeated, or comma-separated): each its own. One URL for
    several UAVs: the first UAV's, and UAV j's on the same host at port + PORT_STEP x (j -
    first id), the layout of ``simvehicle --count N`` and of ArduPilot SITL instances
    (``--ids 1-11 --vehicle udpout://127.0.0.1:14560`` flies ``simvehicle --count 11``;
    PX4's 14540 + i lie one apart: list them). LinkUrlError (a ValueError) otherwise."""
    urls = [u.strip() for text in urls for u in text.split(",") if u.strip()]
    if len(urls) == len(ids):
        for url in urls:
            parse_url(url)
        return tuple(urls)
    if len(urls) != 1:
        raise LinkUrlError(f"{len(urls)} vehicle URLs for {len(ids)} UAVs: give one per UAV (in "
                           "id order) or one, the first UAV's (the others +10 ports each)")
    first = parse_url(urls[0])
    if first.scheme == "serial":
        raise LinkUrlError(f"vehicle URL {urls[0]!r} for {len(ids)} UAVs: a serial device serves "
                           "one vehicle; give one URL per UAV")
    last_port = first.port + PORT_STEP * (ids[-1] - ids[0])
    if last_port > 65535:
        raise LinkUrlError(f"vehicle URL {urls[0]!r} for UAVs {ids[0]}..{ids[-1]}: their ports "
                           f"(+{PORT_STEP} each) would run to {last_port}, past 65535")
    return tuple(str(LinkUrl(first.scheme, first.host, first.port + PORT_STEP * (i - ids[0])))
                 for i in ids)
