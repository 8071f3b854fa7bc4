import math

import pytest

from sitl.lockstep import FreeRunPacer, Lockstep


def test_only_the_echo_of_the_latest_sample_advances_once():
    ls = Lockstep(timeout=0.05)
    ls.sent(4000, now=0.0)
    assert not ls.echo(0)          # stale
    assert not ls.echo(8000)       # not sent yet
    assert ls.echo(4000)
    assert not ls.echo(4000)       # duplicate
    assert ls.pending is None and ls.steps == 1 and ls.ignored == 3


def test_resend_after_the_timeout_keeps_the_sample():
    ls = Lockstep(timeout=0.05)
    assert ls.time_to_resend(0.0) == math.inf
    ls.sent(4000, now=10.0)
    assert ls.time_to_resend(10.02) == pytest.approx(0.03)
    assert ls.time_to_resend(10.06) <= 0.0
    ls.resent(10.06)
    assert ls.pending == 4000 and ls.resends == 1
    assert ls.time_to_resend(10.08) == pytest.approx(0.03)
    assert ls.echo(4000)


def test_stall_is_reported_once_and_slows_resends():
    ls = Lockstep(timeout=0.05, stall_after=1.0, slow_resend=0.5)
    ls.sent(4000, now=0.0)
    assert not ls.check_stall(0.9)
    assert ls.check_stall(1.0)
    assert not ls.check_stall(1.5)          # once
    ls.resent(1.0)
    assert ls.time_to_resend(1.2) == pytest.approx(0.3)
    assert ls.echo(4000) and ls.recovered() and not ls.recovered()
    ls.sent(8000, now=2.0)
    assert ls.time_to_resend(2.0) == pytest.approx(0.05)


def test_bad_timeout_is_refused():
    with pytest.raises(ValueError):
        Lockstep(timeout=0.0)


def test_free_run_pacer_maps_sim_time_to_wall_time_and_rebases_when_far_behind():
    p = FreeRunPacer(2.0, wall_start=100.0)
    assert p.due(1.0) == pytest.approx(100.5)
    assert p.wait_time(1.0, now=100.2) == pytest.approx(0.3)
    assert p.wait_time(1.0, now=100.505) == pytest.approx(-0.005)   # 10 ms of sim time late: catch up
    assert p.due(2.0) == pytest.approx(101.0)                       # (not re-based)
    assert (p.slips, p.slipped_s) == (0, 0.0)
    assert p.wait_time(1.0, now=100.52) == 0.0                      # 40 ms of sim time late: re-based at now
    assert p.due(2.0) == pytest.approx(101.02)
    assert p.slips == 1 and p.slipped_s == pytest.approx(0.02)      # the 20 ms of wall time given up
    assert p.wait_time(1.5, now=100.80) == 0.0                      # 0.03 s of wall time late again
    assert p.slips == 2 and p.slipped_s == pytest.approx(0.05)
    with pytest.raises(ValueError):
        FreeRunPacer(0.0, 0.0)
    with pytest.raises(ValueError):
        FreeRunPacer(1.0, 0.0, max_catch_up=float("nan"))


def test_free_run_pacer_never_bursts_more_than_its_catch_up_after_a_stall():
    """A 136 ms stall at real time: the samples that follow are spaced on the wall clock again
    after at most 20 ms of simulated time run back to back (five 4 ms samples)."""
    p = FreeRunPacer(1.0, wall_start=0.0)
    sim, now, burst = 0.0, 0.0, 0
    for _ in range(25):                       # 100 ms on schedule
        now = p.due(sim)
        assert p.wait_time(sim, now) == 0.0
        sim += 0.004
    now += 0.136                              # descheduled
    while p.wait_time(sim, now) <= 0.0 and burst < 1000:
        burst += 1                            # due at once: sent back to back
        sim += 0.004
        now += 0.0002                         # 200 us a tick
    assert 1 <= burst <= 6
