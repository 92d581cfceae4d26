"""Hosts for multi-host tests: network namespaces joined to this one by veth links.

Host k (1..) is namespace ``<prefix>h<k>`` with address ``10.<net>.<k>.2/24`` on its end of a
veth pair; this namespace holds ``10.<net>.<k>.1`` on the other end. Each host's subnet is its
own and nothing forwards between them (no default route in a host, no IP forwarding here), so
a host reaches another only through what the test puts on this side of the links (the
routers' relays, tests/faults/link_cutter.py). This namespace reaches every host directly:
the ground station's bus client and the vehicles' ground truth run here.

The kernel here has no netem (RUNTIME-NOTES): latency is added by the relays. Making
namespaces needs root; :func:`unavailable` says why they cannot be made, for a skip.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass

IP_TIMEOUT_S = 20.0


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT_S,
                          check=check)


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can), tried for real."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"swprobe{os.getpid() % 100000}"
    try:
        made = _ip("netns", "add", probe, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot run `ip netns`: {exc}"
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


@dataclass(frozen=True)
class Host:
    index: int
    netns: str
    address: str  # in the namespace
    gateway: str  # this namespace's end of the host's veth link

    def argv(self, *command: str) -> list[str]:
        """``command`` run inside the host (``ip netns exec`` execs it: the same PID)."""
        return ["ip", "netns", "exec", self.netns, *command]


class Hosts:
    """``count`` namespaces, made on entry and deleted (with their links) on exit."""

    def __init__(self, count: int) -> None:
        tag = os.getpid() % 10000
        net = 100 + os.getpid() % 100
        self.hosts = [Host(k, f"sw{tag}h{k}", f"10.{net}.{k}.2", f"10.{net}.{k}.1")
                      for k in range(1, count + 1)]
        self._links = [f"sw{tag}v{k}" for k in range(1, count + 1)]

    def __enter__(self) -> "Hosts":
        try:
            for host, link in zip(self.hosts, self._links):
                _ip("netns", "add", host.netns)
                _ip("link", "add", link, "type", "veth", "peer", "name", f"{link}p")
                _ip("link", "set", f"{link}p", "netns", host.netns)
                _ip("addr", "add", f"{host.gateway}/24", "dev", link)
                _ip("link", "set", link, "up")
                _ip("-n", host.netns, "addr", "add", f"{host.address}/24", "dev", f"{link}p")
                _ip("-n", host.netns, "link", "set", f"{link}p", "up")
                _ip("-n", host.netns, "link", "set", "lo", "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for host, link in zip(self.hosts, self._links):
            _ip("link", "del", link, check=False)  # both ends go
            _ip("netns", "del", host.netns, check=False)

    def __getitem__(self, index: int) -> Host:
        return self.hosts[index - 1]

    def __iter__(self):
        return iter(self.hosts)
