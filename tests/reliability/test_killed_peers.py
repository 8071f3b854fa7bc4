"""Killed peers, with SIGKILL (no goodbye): the simulator dies mid-flight and another one comes;
then the autopilot dies and another one comes. (tests/integration covers a SIGTERMed SITL and
a re-flight after it, a silent pymavlink 'autopilot' replaced by another, and the
ground-station link failsafe; this is the real programs being killed in turn.)"""
import signal
import time

import pytest

from mavio.link import mavlink as M

from tests.integration.flight_helpers import AP, HOLD, SIM, TARGET, Station

from .stack import Stack

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]


def test_killed_simulator_then_killed_autopilot_are_announced_and_replaced(start_process, tmp_path):
    s = Stack(start_process, tmp_path)
    try:
        s.arm_and_take_off()
        # 0. an unsafe request first: TRACK with the camera failed (no target estimate)
        assert s.sim.param_set("SIM_CAM_FAIL", 1.0, target=SIM).param_value == 1.0
        s.wait(lambda: _estimate_gone(s), 10.0, "the target estimate to lapse")
        mark = time.monotonic()
        assert s.command(M.MAV_CMD_DO_FOLLOW, float(TARGET)) == M.MAV_RESULT_DENIED
        s.wait(lambda: s.gcs.text_seen("TRACK refused: no target estimate", AP, since=mark), 2.0, "the reason")
        assert s.mode() == HOLD
        # 1. SIGKILL the simulator mid-flight: the autopilot announces the loss, keeps running
        mark = time.monotonic()
        s.sitl.popen.send_signal(signal.SIGKILL)
        s.sitl.popen.wait(5)
        s.wait(lambda: s.gcs.text_seen("no IMU samples", AP, since=mark), 5.0, "the sensor-loss announcement")
        s.wait(lambda: not s.armed(), 3.0, "flight termination (IMU lost)")
        hb = len(s.gcs.messages("HEARTBEAT", AP))
        s.pump(1.1)
        assert len(s.gcs.messages("HEARTBEAT", AP)) >= hb + 1          # still alive, still talking
        assert s.ap.popen.poll() is None
        # a new simulator on the same ports: the autopilot resumes on its samples
        mark = time.monotonic()
        s.sim.close()
        s.start_sitl()
        s.sim = Station(f"udpout:127.0.0.1:{s.ctl_port}")
        s.wait(lambda: s.gcs.text_seen("samples resumed", AP, since=mark), 20.0, "samples resumed")
        assert s.gcs.text_seen("simulator restarted", AP, since=mark)
        s.wait(lambda: s.sim_time() > 0.5, 10.0, "the new simulator's clock")
        # 2. SIGKILL the autopilot: the simulator reports its actuator stream stopped, keeps running
        mark = time.monotonic()
        s.ap.popen.send_signal(signal.SIGKILL)
        s.ap.popen.wait(5)
        s.wait(lambda: s.sim.text_seen("actuator stream stopped", SIM, since=mark), 5.0,
               "the simulator's stopped-stream announcement")
        t_stopped = s.sim_time()
        s.pump(0.6)
        assert s.sitl.popen.poll() is None
        assert s.sim_time() - t_stopped < 0.05       # lockstep: no echo, no advance (and no crash)
        # a restarted autopilot (a new process, a new address) is taken on and the clock moves again
        mark = time.monotonic()
        s.gcs.close()
        s.start_autopilot()
        s.gcs = Station(f"udpout:127.0.0.1:{s.gcs_port}")
        s.wait(lambda: s.sim.text_seen("actuator stream resumed", SIM, since=mark), 20.0, "stream resumed")
        assert s.sim.text_seen("autopilot link: heard system 1", SIM, since=mark)
        t_resumed = s.sim_time()
        s.wait(lambda: s.sim_time() > t_resumed + 1.0, 10.0, "the clock moving with the new autopilot")
        s.wait(lambda: s.gcs.msg(AP, "HEARTBEAT") is not None, 5.0, "the new autopilot's heartbeat")
    finally:
        s.close()


def _estimate_gone(s) -> bool:
    """No LANDING_TARGET estimate from the autopilot for 0.3 s (it streams one while valid)."""
    last = [w for w, m in s.gcs.log if m.get_type() == "LANDING_TARGET" and m.get_srcSystem() == AP]
    return not last or time.monotonic() - last[-1] > 0.3
