"""One CPU for a lockstep pair: choosing it and pinning processes to it.

In lockstep the simulator and the autopilot never compute at the same time: each waits for
the other's datagram. On this kind of VM a hand-off between two processes on the same CPU
costs about 3.5 us, across CPUs about 30 us (the wake-up of an idle CPU), so a pair pinned
together is never slower for the pair, and leaves the other CPU whole to the ground station
(or to a second flight of a sweep). Measured in docs/performance.md.

``claim_cpu()`` reserves a CPU for one pair among those this process may use, with an
exclusive ``flock`` on ``<tmp>/quadtrack-cpu/cpuN.lock`` held for as long as the claim is
open (the kernel drops it when the process dies, so a crash leaves nothing behind):
parallel flights take different CPUs; when every CPU is taken the claim is empty and the
scheduler places the processes as usual.
"""
from __future__ import annotations

import fcntl
import os
import tempfile

__all__ = ["CpuClaim", "allowed_cpus", "claim_cpu", "pin"]


def allowed_cpus() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):   # not Linux
        return []


def pin(cpu: int, pid: int = 0) -> None:
    """Run process ``pid`` (0: this one) on CPU ``cpu`` only; threads it starts later inherit it."""
    os.sched_setaffinity(pid, {int(cpu)})


class CpuClaim:
    """A reserved CPU (``cpu`` is None when none could be reserved); ``close()`` releases it."""

    def __init__(self, cpu: int | None = None, fd: int | None = None):
        self.cpu = cpu
        self._fd = fd

    def close(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            finally:
                self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self) -> str:
        return f"CpuClaim(cpu={self.cpu})"


def claim_cpu(lock_dir: str | None = None, prefer_last: bool = True) -> CpuClaim:
    """Reserve a CPU nobody else's claim holds. With ``prefer_last`` the highest-numbered CPU
    comes first (CPU 0 takes most interrupts and system daemons)."""
    cpus = allowed_cpus()
    if len(cpus) < 2:
        return CpuClaim()                # one CPU: nothing to choose, nothing to gain
    lock_dir = lock_dir or os.path.join(tempfile.gettempdir(), "quadtrack-cpu")
    try:
        os.makedirs(lock_dir, exist_ok=True)
    except OSError:
        return CpuClaim()
    for cpu in (reversed(cpus) if prefer_last else cpus):
        try:
            fd = os.open(os.path.join(lock_dir, f"cpu{cpu}.lock"), os.O_RDWR | os.O_CREAT, 0o666)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        return CpuClaim(cpu, fd)
    return CpuClaim()
