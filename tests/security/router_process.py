"""A Zenoh router in its own process, opened from a config file, for the security tests.

Run as ``python -m tests.security.router_process CONFIG``: prints ``ready`` once the router
listens and closes its session cleanly when its stdin closes or on SIGTERM.
"""

from __future__ import annotations

import signal
import sys
import threading

import zenoh


def main(config_path: str) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with zenoh.open(zenoh.Config.from_file(config_path)):
        print("ready", flush=True)
        # stdin closing (the test's handle going away) also stops the router.
        threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
        stop.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
