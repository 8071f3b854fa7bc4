"""Free loopback UDP ports, for a program (``quad-gcs run``) or a test that starts processes
which bind them."""
from __future__ import annotations

import socket

__all__ = ["free_udp_port", "free_udp_ports"]


def free_udp_ports(count: int) -> list[int]:
    """``count`` distinct UDP ports free right now on 127.0.0.1 (all bound to port 0 at once,
    so the kernel cannot hand out one twice). Another process may still take one before the
    child binds it: a caller that must not fail retries with new ports (``quad-gcs run`` does)."""
    socks = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_udp_port() -> int:
    return free_udp_ports(1)[0]
