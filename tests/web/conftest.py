"""The run folders of tests/launcher: kept when a test fails, for their logs."""

from tests.launcher.conftest import kept_on_failure, pytest_runtest_makereport  # noqa: F401
