"""Messages from one vehicle kept for whoever awaits the next that matches a test.

Request-reply exchanges (the mission protocol) wait on an :class:`Inbox` while the link's
other traffic flows on through its handlers. Bounded: nobody waits for old traffic, so
when it is full the oldest message goes.
"""

from __future__ import annotations

import asyncio
from typing import Callable

DEFAULT_SIZE = 4096


class Inbox:
    """``put(msg)`` from a link's handler; ``await recv(test, timeout_s)``; ``drain()``.

    ``source()`` is the vehicle's sysid once known (None: any sender): a message from
    another system is skipped.
    """

    def __init__(self, source: Callable[[], int | None] = lambda: None, maxsize: int = DEFAULT_SIZE) -> None:
        self._queue: asyncio.Queue = asyncio.Queue(maxsize=maxsize)
        self._source = source

    def put(self, msg) -> None:
        if self._queue.full():
            self._queue.get_nowait()
        self._queue.put_nowait(msg)

    async def recv(self, test: Callable[[object], bool], timeout_s: float):
        """The next message for which ``test(msg)`` holds, or None after ``timeout_s``."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            remaining = deadline - loop.time()
            if remaining <= 0:
                return None
            try:
                msg = await asyncio.wait_for(self._queue.get(), remaining)
            except asyncio.TimeoutError:
                return None
            source = self._source()
            if source is not None and msg.get_srcSystem() != source:
                continue
            if test(msg):
                return msg

    def drain(self) -> None:
        """Forget what arrived so far (stale answers of an earlier exchange)."""
        while not self._queue.empty():
            self._queue.get_nowait()
