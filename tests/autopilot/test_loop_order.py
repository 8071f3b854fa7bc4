"""PX4's loop order in quad-autopilot (docs/control.md, "The loops' order"): in flight, a sample's
inner loops (attitude, rate, mixer) run before the send against the setpoint the last sample's
outer loops (altitude, horizontal, thrust direction) left; the commander, the navigator and the
outer loops run after the send. The split cascade against the single-rate law and the compiled
step against the loop objects; in the app, the order and what must still happen in the sample it
takes effect (disarm, idle, resets, the frame change at a disarm), in both profiles."""
import math
import random
import time

import pytest

from autopilot.app import Autopilot
from autopilot.commander import Mode
from autopilot.control import Cascade, ControlInput, ControlParams, ControlSetpoint, Mixer, frame_rotors
from autopilot.control import kernels
from autopilot.params import ParamTable
from mavio.link import mavlink
from mavio.ports import free_udp_ports

from .test_control_kernels import KERNELS, _close, _inputs

G = 9.80665
_compiled = pytest.param(True, marks=pytest.mark.skipif(KERNELS is None, reason="numba not available"))


def _cascade(compiled: bool, frame="plus", **params) -> Cascade:
    p = ControlParams().with_values(**params) if params else ControlParams()
    c = Cascade(p, Mixer.from_geometry(frame_rotors(frame, 0.05), 0.0086))
    if compiled:
        assert c.use_kernel()
    return c


def _inputs_est(rng, k):
    """test_control_kernels' inputs with the climb rate = -v_down, as outer_step reads an estimate."""
    inp, sp = _inputs(rng, k)
    return ControlInput(inp.q, inp.roll, inp.pitch, inp.yaw, inp.rates, inp.vel_ned, inp.height, -inp.vel_ned[2],
                        inp.target_size_px), sp


def _same_status(a, b, k):
    for name in a.__dataclass_fields__:
        _close(getattr(a, name), getattr(b, name), f"{name} at {k}")


# ---------------------------------------------------------------------------------- the cascade
@pytest.mark.parametrize("compiled", [False, _compiled])
def test_outer_then_inner_on_one_sample_is_command_bit_for_bit(monkeypatch, compiled):
    if compiled:
        monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    whole, split = _cascade(compiled), _cascade(compiled)
    rng = random.Random(21)
    for k in range(1500):
        inp, sp = _inputs_est(rng, k)
        if k == 700:
            whole.reset()
            split.reset()
        m_ref, s_ref = whole.update(0.004, inp, sp)
        thrust = split.outer_step(0.004, inp, inp.target_size_px, sp)
        m = split.inner_step(0.004, inp.q, inp.rates)
        assert m == m_ref and thrust == s_ref.thrust_sp, k
        if k % 7 == 0:
            assert split.status == s_ref, k


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_the_split_compiled_follows_the_split_loop_objects(monkeypatch, frame):
    """quad-autopilot's order: inner step k on the setpoint of outer step k-1, then outer step k;
    with resets, a thrust cut, non-finite inputs to either part and a parameter change."""
    if KERNELS is None:
        pytest.skip("numba not available")
    monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    ref, fast = _cascade(False, frame), _cascade(True, frame)
    rng = random.Random(17)
    held = 0
    for k in range(3000):
        inp, sp = _inputs(rng, k)
        if k in (900, 1900):
            ref.reset()
            fast.reset()
        if k == 1500:
            p = ref.params.with_values(MPC_XY_P=2.0, MC_ROLL_P=8.0, MPC_Z_I=4.0)
            ref.set_params(p)
            fast.set_params(p)
        if k == 2500:
            sp = ControlSetpoint("hold", thrust_cut=True)
        q, rates = inp.q, inp.rates
        if k % 89 == 5:
            rates = (rates[0], math.nan, rates[2])
        if k % 97 == 11:
            inp = ControlInput(inp.q, inp.roll, inp.pitch, inp.yaw, inp.rates, (math.inf, 0.0, 0.0), inp.height,
                               inp.climb_rate, inp.target_size_px)
        if ref.has_setpoint:
            m_ref, m_fast = ref.inner_step(0.004, q, rates), fast.inner_step(0.004, q, rates)
            _close(m_ref, m_fast, f"motors at {k}")
            held += 1
        else:
            assert not fast.has_setpoint
        t_ref = ref.outer_step(0.004, inp, inp.target_size_px, sp)
        t_fast = fast.outer_step(0.004, inp, inp.target_size_px, sp)
        _close(t_ref, t_fast, f"thrust at {k}")
        if k % 3 == 0 and ref.status is not None:
            _same_status(ref.status, fast.status, k)
    assert held > 2900 and ref.rejected == fast.rejected > 40


@pytest.mark.parametrize("compiled", [False, _compiled])
def test_no_setpoint_after_a_reset_and_zeros_after_a_cut(monkeypatch, compiled):
    if compiled:
        monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    c = _cascade(compiled)
    assert not c.has_setpoint
    with pytest.raises(RuntimeError, match="no setpoint held"):
        c.inner_step(0.004, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    rng = random.Random(2)
    inp, sp = _inputs(rng, 0)
    c.outer_step(0.004, inp, None, sp)
    assert c.has_setpoint and max(c.inner_step(0.004, inp.q, inp.rates)) > 0.0
    c.reset()
    assert not c.has_setpoint and c.status is None
    assert c.outer_step(0.004, inp, None, ControlSetpoint("level", thrust_cut=True)) == 0.0
    assert c.has_setpoint and c.inner_step(0.004, inp.q, inp.rates) == (0.0,) * 4


@pytest.mark.parametrize("compiled", [False, _compiled])
def test_a_non_finite_input_holds_the_setpoint_or_the_command(monkeypatch, compiled):
    if compiled:
        monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    a, b = _cascade(compiled), _cascade(compiled)
    rng = random.Random(4)
    for k in range(60):
        inp, sp = _inputs(rng, k)
        for c in (a, b):
            if c.has_setpoint:
                c.inner_step(0.004, inp.q, inp.rates)
            c.outer_step(0.004, inp, inp.target_size_px, sp)
    inp, sp = _inputs(rng, 60)
    bad = ControlInput(inp.q, inp.roll, math.nan, inp.yaw, inp.rates, inp.vel_ned, inp.height, inp.climb_rate)
    thrust = b.status.thrust_sp
    assert b.outer_step(0.004, bad, None, sp) == thrust and b.rejected == 1   # the held setpoint stays
    # b's next inner step runs on the setpoint a had before its (skipped) outer step: the same command
    m_b = b.inner_step(0.004, inp.q, inp.rates)
    m_a = a.inner_step(0.004, inp.q, inp.rates)
    assert m_a == m_b
    assert b.inner_step(0.004, (math.nan, 0.0, 0.0, 1.0), inp.rates) == m_b and b.rejected == 2
    assert b.inner_step(0.0, inp.q, inp.rates) == m_b and b.rejected == 3


@pytest.mark.parametrize("compiled", [False, _compiled])
def test_the_mixer_saturation_freezes_the_next_inner_steps_rate_integrators(monkeypatch, compiled):
    """Anti-windup between the loops in the split order: a saturated mix on one inner step
    freezes the rate integrators on the next, whatever the outer step between them does."""
    if compiled:
        monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    # no D (its kick would clip the PID's own output, which stops the integrator by itself)
    c = _cascade(compiled, MC_ROLLRATE_I=2.0, MC_ROLLRATE_D=0.0, MC_PITCHRATE_D=0.0)
    level = ControlInput((1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, 0.0)
    sp = ControlSetpoint("hold", pos_err_ne=(0.0, 0.0), height_sp=1.0)
    c.outer_step(0.004, level, None, sp)

    def integrals():
        if compiled:
            return tuple(c._S[5 * k] for k in range(3))
        return tuple(pid._integral for pid in c.rate._pids)

    c.inner_step(0.004, level.q, (0.0, 0.0, 0.0))
    assert not c.status.saturated
    before = integrals()
    c.inner_step(0.004, level.q, (-14.0, 0.0, 0.0))        # roll torque ~0.56: the mix's spread > 1
    assert c.status.saturated
    after_first = integrals()
    assert after_first != before                             # integrated: it was not saturated before
    c.outer_step(0.004, level, None, sp)
    c.inner_step(0.004, level.q, (-14.0, 0.0, 0.0))
    assert c.status.saturated
    assert integrals() == after_first                        # frozen by the previous inner step's saturation


@pytest.mark.parametrize("compiled", [False, _compiled])
def test_the_tilt_limit_freezes_the_next_outer_steps_velocity_integrators(monkeypatch, compiled):
    if compiled:
        monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    c = _cascade(compiled, MPC_XY_VEL_I=1.0, MPC_XY_I=0.0, MPC_TILTMAX_AIR=0.2)   # 11 deg: under 5.5 m/s^2
    inp = ControlInput((1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, 0.0)
    small = ControlSetpoint("hold", pos_err_ne=(0.01, 0.0), height_sp=1.0)
    big = ControlSetpoint("hold", pos_err_ne=(5.0, 0.0), height_sp=1.0)

    def integrals():
        if compiled:
            return c._S[5 * kernels.PID_VEL_N], c._S[5 * kernels.PID_VEL_E]
        return c.horizontal._pid_n._integral, c.horizontal._pid_e._integral

    c.outer_step(0.004, inp, None, small)
    c.inner_step(0.004, inp.q, inp.rates)
    first = integrals()
    c.outer_step(0.004, inp, None, small)                    # not limited: the velocity I integrates
    assert integrals() != first
    c.outer_step(0.004, inp, None, big)                      # the tilt limit cuts this demand ...
    assert c._tilt_limited if not compiled else c._S[kernels.S_TILT_LIMITED] == 1.0
    limited = integrals()
    c.inner_step(0.004, inp.q, inp.rates)
    c.outer_step(0.004, inp, None, big)                      # ... so the next outer step's I holds
    assert integrals() == limited


# ---------------------------------------------------------------------------------- the app
class _Recorder:
    """The order of the cascade's steps and the sends of one Autopilot, with what was sent."""

    def __init__(self, ap):
        self.events = []
        c = ap.cascade
        for name in ("inner_step", "outer_step", "command", "reset"):
            self._wrap(c, name)
        send = ap.sim.send_actuators

        def sent(time_usec, motors, armed):
            self.events.append(("send", tuple(motors), armed))
            send(time_usec, motors, armed)

        ap.sim.send_actuators = sent

    def _wrap(self, obj, name):
        real = getattr(obj, name)

        def call(*a, **k):
            self.events.append((name,))
            return real(*a, **k)

        setattr(obj, name, call)

    def take(self):
        out, self.events = self.events, []
        return [e[0] for e in out], [e for e in out if e[0] == "send"]


class _Feed:
    """A hovering vehicle's simulator stream, one sample at a time (range and flow every 5th, a
    camera frame when asked), handed to the app as the sim link hands them over."""

    def __init__(self, ap, seed=1):
        self.ap = ap
        self.rng = random.Random(seed)
        self.k = 0
        self.t = 1_000_000

    def sample(self, *, camera=False, reset=False):
        rng, t, k = self.rng, self.t, self.k
        msgs = []
        if k % 5 == 0:
            msgs.append(mavlink.MAVLink_hil_optical_flow_message(
                t, 0, 20000, rng.gauss(0, 1e-3), rng.gauss(0, 1e-3), 0.0, 0.0, 0.0, 2000, 255, 0, 1.0))
        if k % 5 == 2:
            msgs.append(mavlink.MAVLink_distance_sensor_message(
                t // 1000, 5, 400, 100, mavlink.MAV_DISTANCE_SENSOR_LASER, 0, mavlink.MAV_SENSOR_ROTATION_PITCH_270,
                1, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0), 100))
        if camera:
            msgs.append(mavlink.MAVLink_landing_target_message(
                t, 0, mavlink.MAV_FRAME_BODY_FRD, 0.01, -0.01, 1.0, 0.2, 0.05, 0.01, 0.01, 1.0,
                (1.0, 0.0, 0.0, 0.0), mavlink.LANDING_TARGET_TYPE_VISION_OTHER, 1))
        msgs.append(mavlink.MAVLink_hil_sensor_message(
            t, rng.gauss(0, 0.05), rng.gauss(0, 0.05), -G + rng.gauss(0, 0.05), rng.gauss(0, 0.003),
            rng.gauss(0, 0.003), rng.gauss(0, 0.003), 0.2, 0.0, 0.43, 1013.0, 0.0, 0.0, 20.0,
            0x1FF | (1 << 31 if reset else 0)))
        wall = time.monotonic()
        for m in msgs:
            self.ap._on_sim_message(m, wall)
        self.k += 1
        self.t += 4000

    def run(self, n):
        for _ in range(n):
            self.sample()


def _autopilot(profile="sitl"):
    sim_port, gcs_port = free_udp_ports(2)
    return Autopilot(ParamTable(profile=profile), sim_url=f"udpout:127.0.0.1:{sim_port}",
                     gcs_urls=(f"udpin:127.0.0.1:{gcs_port}",), profile=profile, log=None)


def _flying(profile="sitl"):
    ap = _autopilot(profile)
    feed = _Feed(ap)
    feed.run(300)                          # aligned, on the ground
    assert ap.commander.arm((), force=True).accepted
    feed.run(5)                            # STANDBY: idle
    if profile == "hardware":
        # as if the flight-control board flew our setpoints (until it does, the board link holds
        # the cascade at rest: services/offboard.py)
        ap.sim._engaged = True
    rec = _Recorder(ap)
    assert ap.commander.takeoff(1.0).accepted
    return ap, feed, rec


@pytest.mark.parametrize("profile", ["sitl", "hardware"])
def test_in_flight_the_inner_loops_before_the_send_the_outer_loops_after(profile):
    ap, feed, rec = _flying(profile)
    try:
        feed.sample()                      # the first sample of the flight: no setpoint held, whole
        calls, _ = rec.take()
        assert calls.index("command") < calls.index("send") and "inner_step" not in calls
        for k in range(40):
            feed.sample()
            calls, sends = rec.take()
            assert calls == ["inner_step", "send", "outer_step"], (k, calls)
            assert sends[0][2] is True and max(sends[0][1]) > 0.0
        # a camera measurement: fused before the send, the whole sample before it
        feed.sample(camera=True)
        calls, _ = rec.take()
        assert calls == ["command", "send"], calls
        feed.sample()
        assert rec.take()[0] == ["inner_step", "send", "outer_step"]
    finally:
        ap.close()


def test_the_outer_step_acts_from_the_next_sample():
    """Sample k+1's command comes from the attitude setpoint and collective the outer step of
    sample k left (with k+1's own attitude and rates); its own outer step then moves them."""
    ap, feed, rec = _flying()
    try:
        feed.run(20)
        c = ap.cascade
        at_send = []
        send = ap.sim.send_actuators

        def spy(time_usec, motors, armed):
            s = c.status
            at_send.append((s.q_sp, s.thrust_sp))
            send(time_usec, motors, armed)

        ap.sim.send_actuators = spy
        moved = 0
        for _ in range(20):
            s = c.status
            left = (s.q_sp, s.thrust_sp)        # what sample k's outer step left
            feed.sample()
            assert at_send[-1] == left           # sample k+1's inner step used it
            s = c.status
            moved += (s.q_sp, s.thrust_sp) != left
        assert moved >= 15
    finally:
        ap.close()


@pytest.mark.parametrize("profile,how", [("sitl", "kill"), ("hardware", "kill"), ("sitl", "imu_lost")])
def test_a_disarm_between_samples_cuts_the_next_command(profile, how):
    ap, feed, rec = _flying(profile)
    try:
        feed.run(20)
        rec.take()
        if how == "kill":
            assert ap.commander.disarm(force=True).accepted     # MAV_CMD_COMPONENT_ARM_DISARM, forced
        else:
            ap._imu_lost()                                      # the IMU-lost failsafe: flight termination
        assert not ap.commander.armed
        feed.sample()
        calls, sends = rec.take()
        assert sends == [("send", (0.0,) * 4, False)]
        assert "inner_step" not in calls and "outer_step" not in calls and not ap.cascade.has_setpoint
    finally:
        ap.close()


def test_the_commanders_disarm_after_the_send_cuts_the_next_command_and_applies_the_frame():
    """The commander runs after the send: a touchdown it sees on sample k (in LAND) disarms, and
    sample k+1's command is the cut; a frame parameter set in flight is applied at that disarm."""
    ap, feed, rec = _flying()
    try:
        feed.run(20)
        assert ap.commander.set_mode(Mode.LAND).accepted
        feed.run(3)
        old_mixer = ap.cascade.mixer
        ap.params.set("CA_FRAME", 1.0)                      # X: waits for the disarm
        feed.sample()
        assert ap.cascade.mixer is old_mixer and ap._frame_pending
        rec.take()
        ap.navigator.touchdown = True                       # what the navigator reports on the ground
        feed.sample()
        calls, sends = rec.take()
        assert calls[:2] == ["inner_step", "send"] and max(sends[0][1]) > 0.0 and sends[0][2] is True
        assert not ap.commander.armed                        # decided after that send
        assert ap.cascade.mixer is not old_mixer and ap.cascade.mixer.roll_factors != old_mixer.roll_factors
        feed.sample()
        calls, sends = rec.take()
        assert sends == [("send", (0.0,) * 4, False)] and "inner_step" not in calls
    finally:
        ap.close()


def test_standby_idles_without_a_setpoint_and_takeoff_starts_whole():
    ap = _autopilot()
    try:
        feed = _Feed(ap)
        feed.run(300)
        assert ap.commander.arm((), force=True).accepted
        rec = _Recorder(ap)
        idle = ap.params["ARM_IDLE_THR"]
        for _ in range(5):
            feed.sample()
            calls, sends = rec.take()
            assert sends == [("send", (idle,) * 4, True)]
            assert "inner_step" not in calls and "outer_step" not in calls and not ap.cascade.has_setpoint
        assert ap.commander.takeoff(1.0).accepted
        feed.sample()
        calls, sends = rec.take()
        assert "command" in calls and "inner_step" not in calls and ap.cascade.has_setpoint
    finally:
        ap.close()


@pytest.mark.parametrize("verdict", ["reset", "gap"])
def test_a_sensor_reset_or_gap_in_flight_resets_the_held_setpoint_and_runs_whole(verdict):
    ap, feed, rec = _flying()
    try:
        feed.run(30)
        rec.take()
        assert ap.cascade.has_setpoint
        if verdict == "reset":
            feed.t -= 2_000_000                              # a restarted simulator: an earlier clock
        else:
            feed.t += 300_000                                # 0.3 s without samples: > IN_MAX_DT
        resets = ap.ekf.counters.get("resets", 0)
        feed.sample(reset=verdict == "reset")
        assert ap.ekf.counters.get("resets", 0) == resets + 1
        calls, _ = rec.take()
        assert calls[0] == "reset" and "inner_step" not in calls
        assert calls.index("command") < calls.index("send")
        feed.sample()
        assert rec.take()[0] == ["inner_step", "send", "outer_step"]
    finally:
        ap.close()
