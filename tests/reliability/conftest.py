"""Fixtures of the reliability tests: the integration tests' process fixture (every process
started is ended by PID in teardown, its output printed when a test fails)."""
from tests.integration.conftest import pytest_runtest_makereport, start_process  # noqa: F401
