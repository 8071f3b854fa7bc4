"""This process's own peak memory, as both programs report it on exit.

``resource.getrusage(RUSAGE_SELF).ru_maxrss`` is not the program's own peak on Linux: the
maximum resident set size is kept across ``execve`` (getrusage(2)), so a program started by a
large parent (a test suite at ~400 MB) reported the parent's peak (412 MB measured for a
122 MB quad-autopilot). ``VmHWM`` of ``/proc/self/status`` starts again at the exec: that is
read where it exists, ``ru_maxrss`` elsewhere.
"""
from __future__ import annotations

__all__ = ["peak_rss_mb"]


def peak_rss_mb() -> float:
    """Peak resident set size of this process since its program started [MB]."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0          # kB
    except (OSError, ValueError, IndexError):
        pass
    import resource
    import sys

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0   # bytes on macOS, KiB else
