"""Settings of the whole test run."""

from __future__ import annotations

import os

from agent.command_line import SIGNING_KEY_ENV, SWARM_ENV, ZENOH_ENV


def pytest_configure(config) -> None:
    # An operator's shell may export these (README); the tests choose their own buses, names
    # and keys, for this process and every process it starts.
    for variable in (ZENOH_ENV, SWARM_ENV, SIGNING_KEY_ENV):
        os.environ.pop(variable, None)
