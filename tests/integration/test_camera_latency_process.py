"""quad-sitl with a camera latency as a real process: the frame's stages run while it waits for
the echo, and the stream is the one a quad-sitl that finishes every frame at its publish tick
(``--camera-sync``) sends, whatever the echo's timing; each LANDING_TARGET leaves at the first
tick at or after its capture + latency, stamped with the capture."""
from __future__ import annotations

import random
import re
import time

import pytest

from tests.integration.test_sitl_process import CLIMB, Peer, is_sensor, start_sitl

pytestmark = pytest.mark.integration

LATENCY_MS = 12.0


def _fly(start_process, *extra, ticks=450, seed=0):
    """Climb over the target for ``ticks`` samples, echoing each after a random delay (0 to
    0.6 ms: none, part or all of a frame's stages fit in the wait); every message per tick."""
    proc, ap_port, _ = start_sitl(start_process, "--camera-latency-ms", str(LATENCY_MS), "--spin-us", "500", *extra)
    ap = Peer(ap_port, 1, 1)
    rng = random.Random(seed)
    ticks_seen = []
    try:
        ap.heartbeat()
        sample = ap.wait_for(is_sensor, 5.0)
        pending = []
        for k in range(ticks):
            assert sample is not None, "the SITL stopped streaming"
            ticks_seen.append((sample.time_usec, bytes(sample.get_payload()),
                               [(m.time_usec, m.angle_x, m.angle_y, m.distance, m.size_x, m.size_y)
                                for m in pending if m.get_type() == "LANDING_TARGET"]))
            delay = rng.choice([0.0, 0.0, 0.0002, 0.0006])
            t_end = time.perf_counter() + delay
            while time.perf_counter() < t_end:
                pass
            ap.echo(sample.time_usec, CLIMB, True)
            expected = sample.time_usec + 4000
            pending = []
            sample = None
            deadline = time.monotonic() + 5.0
            while sample is None and time.monotonic() < deadline:
                for m in ap.drain(0.05):
                    if is_sensor(m) and m.time_usec == expected:
                        sample = m
                    elif not is_sensor(m):
                        pending.append(m)
            if k % 100 == 0:
                ap.heartbeat()
    finally:
        ap.close()
    assert proc.terminate_and_wait(5.0) == 0
    return ticks_seen, proc.stderr()


def test_idle_stages_give_the_stream_of_a_synchronous_camera(start_process):
    idle, log_idle = _fly(start_process)
    sync, log_sync = _fly(start_process, "--camera-sync", seed=1)
    assert idle == sync
    # the frames captured since the target came into view, each published 12 ms later
    # (in the datagram of that tick, before its HIL_SENSOR: the messages read with it)
    targets = [(t, lt) for t, _, lts in idle for lt in lts]
    assert len(targets) >= 20
    for t_tick, lt in targets:
        assert t_tick == lt[0] + 12000      # capture + 12 ms: on the 4 ms grid the first tick at or after
    stages = [int(re.search(r"while waiting for the echo, in (\d+) stages", log).group(1)) for log in (log_idle, log_sync)]
    # stages ran in the waits (how many depends on the machine's load: a wait gives its work up
    # when its CPU is wanted, mavio.spin), none with --camera-sync
    assert stages[0] > 10 and stages[1] == 0, (log_idle, log_sync)
