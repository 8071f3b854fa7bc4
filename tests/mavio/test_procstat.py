"""mavio.procstat.peak_rss_mb: a program's own peak, not its parent's (ru_maxrss keeps the
parent's across exec on Linux: quad-autopilot started by a ~400 MB test suite said 412 MB)."""
import subprocess
import sys

import pytest

# a parent of ~300 MB resident starts two children, one of 1 MB and one of 200 MB, and prints
# their figures and its own (the ballast lives in that parent, not in the test runner)
PARENT = r"""
import subprocess, sys
from mavio.procstat import peak_rss_mb
ballast = bytearray(300 << 20)
ballast[::4096] = b"\x01" * len(ballast[::4096])
child = "import sys; from mavio.procstat import peak_rss_mb; b = bytearray(int(sys.argv[1]) << 20); print(peak_rss_mb())"
peaks = [float(subprocess.run([sys.executable, "-c", child, str(mb)], capture_output=True, text=True,
                              timeout=30, check=True).stdout) for mb in (1, 200)]
print(peak_rss_mb(), *peaks)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM is Linux's")
def test_a_child_reports_its_own_peak_not_its_large_parents():
    out = subprocess.run([sys.executable, "-c", PARENT], capture_output=True, text=True, timeout=60, check=True)
    parent, small, large = (float(v) for v in out.stdout.split())
    assert parent > 300
    assert small < 100, f"a 1 MB child of a {parent:.0f} MB parent said {small:.0f} MB (its parent's peak?)"
    assert 200 <= large < 300, f"a 200 MB child said {large:.0f} MB"
