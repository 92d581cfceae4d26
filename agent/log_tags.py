"""Which UAV a log line is about, in a process that may host several UAVs' agents.

Each agent sets :data:`current_uav` in its own asyncio task (``Agent.fly``); the tasks it
starts, its vehicle link's included, inherit it (asyncio copies the context into a new task).
:class:`UavTag` puts it on every record as ``%(uav)s``; lines from elsewhere (the host, Zenoh
threads) carry the process's label instead (its ids: ``1-3``).
"""

from __future__ import annotations

import logging
from contextvars import ContextVar

current_uav: ContextVar[str] = ContextVar("current_uav", default="")


class UavTag(logging.Filter):
    """Sets ``record.uav``: the UAV of the task that logs, else ``default``."""

    def __init__(self, default: str) -> None:
        super().__init__()
        self.default = default

    def filter(self, record: logging.LogRecord) -> bool:
        record.uav = current_uav.get() or self.default
        return True
