"""Settings distribution: the newest revision of each kind, held by every agent.

The ground station publishes a setting once on ``swarm/<s>/cmd/<kind>``. Each agent checks it
(the maths, when applying) and, if it takes it, ``offer``s it to its SettingsStore. The store
answers the queryable on ``swarm/<s>/cmd/**`` (``SwarmBus.serve_settings``), and a joining
agent or ground station asks the swarm with ``SwarmBus.fetch_settings()`` and takes the newest
of each kind among the replies (``merge_newest``). So the current settings live in the swarm
and a late joiner starts on them, not on the next change.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable

from agent.bus.payloads import Setting


def newer(candidate: Setting, current: Setting | None) -> bool:
    """True when ``candidate`` should replace ``current`` (a strictly newer revision).

    Equal revisions keep the current one, so re-receiving what runs is a no-op.
    """
    return current is None or candidate.revision > current.revision


def merge_newest(settings: Iterable[Setting]) -> dict[str, Setting]:
    """The newest setting of each kind among ``settings`` (kind -> setting)."""
    best: dict[str, Setting] = {}
    for s in settings:
        if newer(s, best.get(s.KIND)):
            best[s.KIND] = s
    return best


class SettingsStore:
    """What one process runs: the newest accepted setting of each kind. Thread-safe (the
    queryable answers on a Zenoh thread while the control loop offers new ones)."""

    def __init__(self, initial: Iterable[Setting] = ()) -> None:
        self._lock = threading.Lock()
        self._by_kind: dict[str, Setting] = merge_newest(initial)

    def offer(self, setting: Setting) -> bool:
        """Keep ``setting`` if it is newer than the one of its kind; True when kept."""
        with self._lock:
            if not newer(setting, self._by_kind.get(setting.KIND)):
                return False
            self._by_kind[setting.KIND] = setting
            return True

    def get(self, kind: str) -> Setting | None:
        with self._lock:
            return self._by_kind.get(kind)

    def snapshot(self) -> dict[str, Setting]:
        """kind -> setting, a copy."""
        with self._lock:
            return dict(self._by_kind)

    def revisions(self) -> dict[str, int]:
        """kind -> revision of what runs (for ``UavState.revisions``)."""
        with self._lock:
            return {kind: s.revision for kind, s in self._by_kind.items()}

    def __len__(self) -> int:
        with self._lock:
            return len(self._by_kind)
