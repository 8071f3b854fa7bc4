"""mavio.spin.SpinWait on a real UDP socket pair: data during the spin, after it, never;
the budget learnt from the hand-off times; back-off when spins fail or the CPU is taken."""

import socket
import threading
import time

import pytest

from mavio.spin import SpinWait


@pytest.fixture
def pair():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(rx.getsockname())
    yield rx, tx
    rx.close()
    tx.close()


def _drain(sock):
    try:
        while True:
            sock.recv(65535)
    except BlockingIOError:
        pass


class FakeClock:
    """A clock that moves ``step`` s a call, so hand-off times are exact."""

    def __init__(self, step=1e-5):
        self.t = 0.0
        self.step = step

    def __call__(self):
        self.t += self.step
        return self.t


def test_data_during_the_spin_is_a_hit(pair):
    rx, tx = pair
    calls = []

    def yield_():                   # the peer answers while we spin: on the 3rd round
        calls.append(1)
        if len(calls) == 3:
            tx.send(b"echo")        # loopback delivery: queued at the receiver when send returns

    # a clock that advances 10 us a reading: a round preempted on a loaded host cannot end the
    # 10 ms spin before the 3rd round (with the real clock it now and then did)
    ticks = iter(range(10**6))
    w = SpinWait([rx.fileno()], max_spin_s=0.01, yield_=yield_, contended_s=1.0,
                 clock=lambda: next(ticks) * 1e-5)
    assert w.wait(1.0) is True
    assert w.stats["hit"] == 1 and w.stats["miss"] == 0 and len(calls) == 3
    assert w.ready == [rx.fileno()]          # the readable socket, for the caller
    assert rx.recv(100) == b"echo"


def test_data_after_the_spin_is_a_miss_then_blocks(pair):
    rx, tx = pair
    w = SpinWait([rx.fileno()], max_spin_s=0.0002)
    timer = threading.Timer(0.03, tx.send, (b"late",))
    t0 = time.monotonic()
    timer.start()
    try:
        assert w.wait(2.0) is True
    finally:
        timer.join()
    assert time.monotonic() - t0 >= 0.025
    assert w.stats["miss"] == 1 and w.stats["hit"] == 0
    assert rx.recv(100) == b"late"


def test_nothing_arrives_is_a_timeout(pair):
    rx, _ = pair
    w = SpinWait([rx.fileno()], max_spin_s=0.0002)
    t0 = time.monotonic()
    assert w.wait(0.05) is False
    assert time.monotonic() - t0 >= 0.045
    assert w.stats["timeout"] == 1
    assert w.wait(0.0) is False          # a zero timeout only looks


def test_budget_follows_the_hand_off_times(pair):
    rx, tx = pair
    clock = FakeClock(1e-5)
    rounds = []

    def yield_():                        # the peer answers after 5 rounds (~100 us of the fake clock)
        rounds.append(1)
        if len(rounds) % 5 == 0:
            tx.send(b"x")
            time.sleep(0.0005)

    w = SpinWait([rx.fileno()], max_spin_s=0.002, window=8, clock=clock, yield_=yield_, contended_s=1.0)
    assert w.budget_s == pytest.approx(0.002)
    for _ in range(8):
        assert w.wait(1.0)
        _drain(rx)
    assert w.stats["hit"] == 8
    assert 5e-5 < w.budget_s < 3e-4       # learnt ~1.3 x the ~100 us hand-off, far below the cap
    assert w.spinning


def test_failing_spins_back_off_to_blocking_then_probe_again(pair):
    rx, _ = pair
    w = SpinWait([rx.fileno()], max_spin_s=0.0001, window=4, backoff=3, max_backoff=6, contended_s=1.0)
    for _ in range(4):                    # the peer never answers within the budget
        assert w.wait(0.002) is False
    assert w.stats["backoffs"] == 1 and not w.spinning
    before = w.stats["block"] + w.stats["timeout"]
    for _ in range(3):
        w.wait(0.001)
    assert w.stats["block"] + w.stats["timeout"] == before + 3
    assert w.spinning                     # the back-off is over: it probes again
    for _ in range(4):
        w.wait(0.002)
    assert w.stats["backoffs"] == 2 and w._backoff_left == 6   # doubled


def test_a_taken_cpu_stops_the_spin(pair):
    rx, tx = pair
    clock = FakeClock(1e-6)

    def busy_yield():                     # someone else ran for 1 ms during our yield
        clock.t += 0.001

    w = SpinWait([rx.fileno()], max_spin_s=0.005, window=4, backoff=10, clock=clock, yield_=busy_yield)
    tx.send(b"y")
    time.sleep(0.001)
    assert w.wait(1.0) is True            # data already there: no yield at all
    _drain(rx)
    assert w.stats["hit"] == 1
    for _ in range(3):
        w.wait(0.01)
    assert w.stats["contended"] == 3
    assert not w.spinning                 # backed off after the contended window


def test_bad_arguments():
    with pytest.raises(ValueError):
        SpinWait([], max_spin_s=-1)
    with pytest.raises(ValueError):
        SpinWait([], window=1)


def test_one_taken_cpu_in_a_window_is_no_load(pair):
    rx, tx = pair
    clock = FakeClock(1e-6)
    calls = []

    def yield_():                         # the peer answers in every wait; once, someone else ran 1 ms
        calls.append(1)
        if len(calls) == 1:
            clock.t += 0.001
        tx.send(b"z")
        time.sleep(0.0005)

    w = SpinWait([rx.fileno()], max_spin_s=0.005, window=8, backoff=10, clock=clock, yield_=yield_)
    for _ in range(8):
        assert w.wait(1.0)
        _drain(rx)
    assert w.stats["contended"] == 1 and w.stats["hit"] == 7
    assert w.stats["backoffs"] == 0 and w.spinning    # one taken CPU in a window is no loaded machine


def test_work_runs_between_polls_until_done_then_the_wait_goes_on(pair):
    rx, tx = pair
    steps = []

    def work():                     # three steps of work, nothing arrives meanwhile
        steps.append(1)
        return len(steps) < 3

    w = SpinWait([rx.fileno()], max_spin_s=0.0, yield_=lambda: None)   # never spins: blocks after the work
    threading.Timer(0.05, lambda: tx.send(b"echo")).start()
    t0 = time.monotonic()
    assert w.wait(2.0, work) is True
    assert len(steps) == 3 and time.monotonic() - t0 >= 0.04
    assert w.stats["steps"] == 3 and w.stats["work"] == 0 and w.stats["block"] == 1


def test_data_stops_the_work_at_the_next_poll(pair):
    rx, tx = pair
    steps = []

    def work():                     # the echo arrives during the second step
        steps.append(1)
        if len(steps) == 2:
            tx.send(b"echo")
        return True                 # more left: only the data ends the work

    w = SpinWait([rx.fileno()], max_spin_s=0.001, yield_=lambda: None)
    assert w.wait(1.0, work) is True
    assert len(steps) == 2 and w.ready == [rx.fileno()]
    assert w.stats["work"] == 1 and w.stats["steps"] == 2 and w.stats["hit"] == w.stats["miss"] == 0
    _drain(rx)
    # with the data already there, no work at all
    tx.send(b"echo")
    assert w.wait(1.0, work) is True and len(steps) == 2


def test_a_yield_that_gave_the_cpu_away_ends_the_work_and_the_spin(pair):
    rx, tx = pair
    clock = FakeClock(1e-5)
    steps = []

    def work():
        steps.append(1)
        return True

    def yield_():                   # on the second step's yield someone held the CPU for 1 ms
        if len(steps) == 2:
            clock.t += 0.001
            tx.send(b"echo")        # ... the peer, which answered meanwhile

    w = SpinWait([rx.fileno()], max_spin_s=0.005, yield_=yield_, clock=clock)
    assert w.wait(1.0, work) is True
    assert len(steps) == 2 and w.stats["work_yielded"] == 1
    assert w.stats["hit"] == 0 and w.stats["block"] == 1       # no spin after it: straight to select


def test_a_shared_cpu_stops_the_work_for_a_while_then_it_is_tried_again(pair):
    rx, tx = pair
    clock = FakeClock(1e-6)
    steps = []
    shared = [True]

    def work():
        steps.append(1)
        return True

    def yield_():                   # someone runs on this CPU for 50 us during each yield
        if shared[0]:
            clock.t += 0.00005
            if not steps[1:]:
                tx.send(b"x")       # ... the peer, which answered meanwhile

    w = SpinWait([rx.fileno()], max_spin_s=0.0, work_backoff=4, yield_=yield_, clock=clock)
    assert w.wait(1.0, work) is True
    _drain(rx)
    assert len(steps) == 1 and w.stats["work_yielded"] == 1   # one step, then the work stopped
    for _ in range(4):              # the next 4 waits do no work
        tx.send(b"x")
        assert w.wait(1.0, work) is True
        _drain(rx)
    assert len(steps) == 1 and w.stats["work_skipped"] == 4
    shared[0] = False               # then it is tried again: with the CPU idle it goes on
    calls = []

    def three():
        calls.append(1)
        if len(calls) == 3:
            tx.send(b"x")
        return True

    assert w.wait(1.0, three) is True and len(calls) == 3 and w.stats["work"] == 1
