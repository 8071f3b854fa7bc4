"""Fixtures of the ecosystem tests: the integration tests' process fixture (every process
started is ended by PID in teardown, its logs printed when the test fails) and free TCP ports.
"""
from __future__ import annotations

import socket

from tests.integration.conftest import pytest_runtest_makereport, start_process  # noqa: F401  (re-exported fixtures)


def free_tcp_port() -> int:
    """A loopback TCP port that is free now (for mavsdk_server's gRPC server)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
