"""Real Zenoh client sessions for the security tests, and an inbox that can be waited on."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Callable

import zenoh


def open_client(config: Path | zenoh.Config) -> zenoh.Session:
    conf = config if isinstance(config, zenoh.Config) else zenoh.Config.from_file(str(config))
    return zenoh.open(conf)


def payload(type_: str, sender: str, **fields) -> bytes:
    """A bus payload shaped as docs/architecture.md describes; the ACL acts on keys, not bodies."""
    return json.dumps({"v": 1, "type": type_, "sender": sender, **fields}).encode()


class Inbox:
    """Collects (key, payload, kind) of every sample a subscriber gets; waits on arrivals."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.samples: list[tuple[str, bytes, str]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._cond:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.kind)))
            self._cond.notify_all()

    def keys(self) -> set[str]:
        with self._cond:
            return {key for key, _, _ in self.samples}

    def bodies(self, key: str) -> list[bytes]:
        with self._cond:
            return [body for k, body, _ in self.samples if k == key]

    def samples_of(self, key: str) -> list[tuple[bytes, str]]:
        with self._cond:
            return [(body, kind) for k, body, kind in self.samples if k == key]

    def wait_for(self, predicate: Callable[["Inbox"], bool], timeout_s: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def wait_key(self, key: str, timeout_s: float = 10.0) -> bool:
        return self.wait_for(lambda inbox: key in inbox.keys(), timeout_s)

    def send_until_received(self, send: Callable[[], None], key: str, timeout_s: float = 15.0) -> None:
        """Repeat `send` until `key` arrives: declarations take a moment to reach the router."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            send()
            if self.wait_key(key, timeout_s=0.1):
                return
        raise AssertionError(f"{key} never arrived within {timeout_s} s")
