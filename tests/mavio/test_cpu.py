"""CPU claims for lockstep pairs (mavio.cpu): parallel runs get different CPUs, a released
claim is free again, and a process started pinned runs on its CPU only."""
import os
import subprocess
import sys

import pytest

from mavio.cpu import allowed_cpus, claim_cpu

pytestmark = pytest.mark.skipif(len(allowed_cpus()) < 2, reason="needs two CPUs")


def test_claims_take_different_cpus_and_are_released(tmp_path):
    n = len(allowed_cpus())
    claims = [claim_cpu(str(tmp_path)) for _ in range(n)]
    cpus = [c.cpu for c in claims]
    assert None not in cpus and len(set(cpus)) == n and set(cpus) == set(allowed_cpus())
    extra = claim_cpu(str(tmp_path))
    assert extra.cpu is None                      # all taken: not pinned, not an error
    claims[0].close()
    again = claim_cpu(str(tmp_path))
    assert again.cpu == cpus[0]
    for c in claims[1:] + [again, extra]:
        c.close()


def test_a_claim_held_by_another_process_is_respected(tmp_path):
    # the child holds the first CPU's claim until we tell it to stop
    code = ("import sys; from mavio.cpu import claim_cpu; c = claim_cpu(sys.argv[1]); "
            "print(c.cpu, flush=True); sys.stdin.read()")
    child = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    try:
        theirs = int(child.stdout.readline())
        mine = claim_cpu(str(tmp_path))
        assert mine.cpu is not None and mine.cpu != theirs
        mine.close()
    finally:
        child.stdin.close()
        child.wait(10)
    # the child is gone: its CPU is free again
    with claim_cpu(str(tmp_path)) as c:
        assert c.cpu == theirs


def test_pinned_child_runs_on_that_cpu_only():
    from groundstation.runner import ChildProcess

    cpu = allowed_cpus()[-1]
    log = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"cpu_test_{os.getpid()}.log")
    child = ChildProcess("probe", [sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
                         log, cpu=cpu)
    try:
        child.proc.wait(20)
        with open(log) as fh:
            assert f"[{cpu}]" in fh.read()
    finally:
        child.stop()
        os.remove(log)
