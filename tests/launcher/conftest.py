"""Run folders of the end-to-end tests outlive a failing test, for its logs (pytest's own
tmp_path folders are pruned by the next sessions, which other engineers start all the time)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.when == "call":
        item.call_failed = report.failed


@pytest.fixture
def kept_on_failure(request):
    folder = Path(tempfile.mkdtemp(prefix=f"swarm-{request.node.name[:40]}-"))
    yield folder
    if getattr(request.node, "call_failed", True):
        print(f"\nkept for its logs: {folder}")
    else:
        shutil.rmtree(folder, ignore_errors=True)
