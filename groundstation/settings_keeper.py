"""The ground station's settings keeper: the swarm's current settings, for whoever joins late.

An agent that (re)starts asks the swarm for its settings (``SwarmBus.fetch_settings``). On
the secure bus only the ground station may answer (an agent credential could otherwise hand
late joiners a forged setting: docs/security.md), so `groundstation up` keeps one of these
on its own bus session, with the ground station's credentials: it hears every setting put
on ``cmd/**`` (by `up` itself or by any ground-station command), keeps the newest of each
kind, and answers the settings query with them. On the open bus it is one more answerer.
"""

from __future__ import annotations

from agent.bus.payloads import Setting
from agent.bus.session import SwarmBus
from agent.bus.settings import SettingsStore


class SettingsKeeper:
    """Keeps the newest setting of each kind seen on ``bus`` and serves them to late joiners.

    Call ``start()`` before the first setting is published, so that none is missed (the
    subscriber also hears this session's own publications).
    """

    def __init__(self, bus: SwarmBus) -> None:
        self.bus = bus
        self.store = SettingsStore()

    def start(self) -> SettingsKeeper:
        self.bus.on_settings(self._on_setting)
        self.bus.serve_settings(self.store)
        return self

    def _on_setting(self, setting: Setting, _recv_s: float) -> None:
        self.store.offer(setting)  # an older revision than the one kept is ignored

    def revisions(self) -> dict[str, int]:
        """kind -> revision of what it would hand a late joiner."""
        return self.store.revisions()
