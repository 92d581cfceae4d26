"""COMMAND_LONG with COMMAND_ACK matching, retries and IN_PROGRESS handling.

A COMMAND_ACK names only the command id, so at most one command per id is in flight; a
retry repeats the command with ``confirmation`` incremented, as the MAVLink command
protocol asks. IN_PROGRESS acks extend the wait without resending.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Callable

from agent.vehicle.errors import CommandRejected, CommandTimeout
from agent.vehicle.link import MavlinkLink

log = logging.getLogger(__name__)

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5

RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY",
                8: "COMMAND_INT_ONLY"}


class CommandSender:
    """Sends commands to one target (sysid, compid) over a link and awaits their acks."""

    def __init__(self, link: MavlinkLink, target: Callable[[], tuple[int, int]],
                 detail: Callable[[], str] = lambda: "") -> None:
        self._link = link
        self._target = target
        self._detail = detail  # e.g. the latest STATUSTEXT, to explain a rejection
        self._pending: dict[int, asyncio.Queue] = {}
        self._locks: dict[int, asyncio.Lock] = {}
        link.add_handler("COMMAND_ACK", self._on_ack)

    def _on_ack(self, msg) -> None:
        sysid, _ = self._target()
        if msg.get_srcSystem() != sysid:
            return
        # Acks carry the requester (extension fields, 0 from old firmware): skip others' acks.
        target_system = getattr(msg, "target_system", 0)
        if target_system not in (0, self._link.mav.srcSystem):
            return
        queue = self._pending.get(msg.command)
        if queue is not None:
            queue.put_nowait(msg)

    async def long(self, command: int, params=(), *, timeout_s: float = 1.0, retries: int = 3,
                   in_progress_timeout_s: float = 10.0):
        """Send COMMAND_LONG ``command`` with up to 7 ``params``; return the ACCEPTED ack.

        Raises CommandRejected for any final result but ACCEPTED and CommandTimeout when
        no ack came after ``retries`` attempts of ``timeout_s`` each.
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        lock = self._locks.setdefault(command, asyncio.Lock())
        async with lock:
            queue: asyncio.Queue = asyncio.Queue()
            self._pending[command] = queue
            try:
                return await self._exchange(command, p, queue, timeout_s, retries, in_progress_timeout_s)
            finally:
                del self._pending[command]

    async def _exchange(self, command, p, queue, timeout_s, retries, in_progress_timeout_s):
        loop = asyncio.get_running_loop()
        for confirmation in range(max(1, retries)):
            sysid, compid = self._target()
            self._link.send(self._link.mav.command_long_encode(sysid, compid, command, confirmation, *p))
            deadline = loop.time() + timeout_s
            while True:
                remaining = deadline - loop.time()
                if remaining <= 0:
                    break
                try:
                    ack = await asyncio.wait_for(queue.get(), remaining)
                except asyncio.TimeoutError:
                    break
                if ack.result == MAV_RESULT_IN_PROGRESS:
                    deadline = loop.time() + in_progress_timeout_s
                    continue
                if ack.result == MAV_RESULT_ACCEPTED:
                    return ack
                raise CommandRejected(command, ack.result, self._explain(ack.result))
            log.debug("command %d: no ack (attempt %d)", command, confirmation + 1)
        raise CommandTimeout(f"command {command}: no COMMAND_ACK after {max(1, retries)} attempts "
                             f"of {timeout_s:.2f} s")

    def _explain(self, result: int) -> str:
        name = RESULT_NAMES.get(result, str(result))
        detail = self._detail()
        return f"{name} ({detail})" if detail else name
