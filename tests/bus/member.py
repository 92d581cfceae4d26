"""A minimal swarm member for the bus tests, run as its own process.

``python -m tests.bus.member ENDPOINT SWARM ID``: fetches the swarm's current settings on
join, then takes every newer setting from the bus, serves what it holds to later joiners,
holds its presence token and prints one line per event (flushed):
``fetched {"kind": revision, ...}``, ``ready ID``, ``applied KIND REVISION``.
It runs until SIGTERM/SIGINT (closing its session) or SIGKILL.
"""

from __future__ import annotations

import json
import sys
import threading

from agent.bus.session import SwarmBus
from agent.bus.settings import SettingsStore


def main(endpoint: str, swarm: str, uav_id: int) -> int:
    store = SettingsStore()
    lock = threading.Lock()

    def say(line: str) -> None:
        with lock:
            print(line, flush=True)

    def on_setting(setting, recv_s):
        if store.offer(setting):
            say(f"applied {setting.KIND} {setting.revision}")

    with SwarmBus(endpoint, swarm) as bus:
        bus.on_settings(on_setting)  # before the fetch, so nothing issued meanwhile is missed
        for setting in bus.fetch_settings(own_ids=[uav_id], timeout_s=30.0).values():
            store.offer(setting)
        say("fetched " + json.dumps(store.revisions(), sort_keys=True))
        bus.serve_settings(store)
        bus.declare_presence(uav_id)
        say(f"ready {uav_id}")
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], int(sys.argv[3])))
