"""A simulator that stops sending (SIGSTOP: a descheduled or stalled host) against a link that
loses its samples while the simulator runs on. The autopilot cannot tell them apart while the
link is silent; it can when the samples resume: the paused simulator's next sample follows
the last one (its world paused too), the lost link's comes a second of sensor time later.
Airborne in the sitl profile, IMU loss is therefore judged at resumption (or after 4 x
FS_IMU_TMO of silence): a pause is announced and the flight goes on; lost sensor time is the
IMU-lost flight termination, as before (docs/autopilot.md, "Failsafes")."""
import math
import os
import signal
import time

import pytest

from mavio.proxy import Faults

from tests.integration.flight_helpers import AP, HOLD

from .stack import Stack

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]


def test_a_paused_simulator_is_announced_and_the_flight_goes_on(start_process, tmp_path):
    s = Stack(start_process, tmp_path)              # lockstep
    try:
        s.arm_and_take_off()
        s.wait_sim(1.0, 10.0)
        mark = time.monotonic()
        os.kill(s.sitl.pid, signal.SIGSTOP)          # our own process, by its PID
        try:
            s.pump(1.5)                              # 3 x FS_IMU_TMO of silence
            assert s.gcs.text_seen("no IMU samples", AP, since=mark)
            assert s.armed()                         # the verdict waits for the next sample
        finally:
            os.kill(s.sitl.pid, signal.SIGCONT)
        s.wait(lambda: s.gcs.text_seen("the flight goes on", AP, since=mark), 5.0, "the pause's verdict")
        s.wait_sim(2.0, 10.0)
        assert s.armed() and s.mode() == HOLD
        assert not s.gcs.text_seen("flight termination", AP, since=mark)
        v = s.vehicle_truth()
        assert abs(-v.z - 1.0) < 0.15 and math.hypot(v.x, v.y) < 0.3
    finally:
        s.close()


def test_sensor_time_lost_on_the_link_is_the_imu_lost_termination(start_process, tmp_path):
    s = Stack(start_process, tmp_path, speed=1.0, sim_faults=Faults())     # free-running: the world goes on
    try:
        s.arm_and_take_off(timeout=40.0)
        s.wait_sim(1.0, 10.0)
        mark = time.monotonic()
        s.sim_proxy.set("down", Faults(loss=1.0))
        s.pump(1.0)                                  # a second of samples lost in transit
        s.sim_proxy.set("down", Faults())
        s.wait(lambda: s.gcs.text_seen("flight termination", AP, since=mark), 5.0, "the IMU-lost termination")
        # judged at resumption (not after 4 x FS_IMU_TMO of silence): about 1 s of sensor time lost
        lost = [t for w, src, t in s.gcs.texts if src == AP and w >= mark and "of sensor time lost" in t]
        assert len(lost) == 1 and 0.8 <= float(lost[0].split("sensor link: ")[1].split(" s")[0]) <= 1.6, lost
        s.wait(lambda: not s.armed(), 3.0, "disarmed")
    finally:
        s.close()
