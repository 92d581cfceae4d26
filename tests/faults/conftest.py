"""One flying swarm serves every fault test (starting one costs a minute on a loaded machine).

Tests run in file order; each one starts from a formed V and leaves one.
"""

from __future__ import annotations

import pytest

from tests.faults.flight import start_flying_swarm


@pytest.fixture(scope="package")
def swarm(tmp_path_factory):
    s = start_flying_swarm(tmp_path_factory.mktemp("faults"))
    try:
        yield s
    finally:
        s.stop()
