"""Mixer: the geometry table's signs for both frames, and the saturation priorities."""
import math

import pytest

from autopilot.control.mixer import Mixer, frame_rotors

ARM = 0.05
RATIO = 0.006          # k_Q / k_T [m]


def plus():
    return Mixer.from_geometry(frame_rotors("plus", ARM), RATIO)


def quad_x():
    return Mixer.from_geometry(frame_rotors("x", ARM), RATIO)


def deltas(mixer, roll=0.0, pitch=0.0, yaw=0.0, thrust=0.5):
    base = mixer.mix(0.0, 0.0, 0.0, thrust)
    return [round(c - b, 9) for c, b in zip(mixer.mix(roll, pitch, yaw, thrust), base)]


def test_frame_rotors_follow_the_brief_numbering():
    # plus: 1 back, 2 right, 3 front, 4 left; 1 and 3 CW (+1), 2 and 4 CCW (-1)
    assert frame_rotors("plus", ARM) == ((-ARM, 0.0, 1), (0.0, ARM, -1), (ARM, 0.0, 1), (0.0, -ARM, -1))
    # x (PX4): 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW
    d = ARM / math.sqrt(2)
    expected = (((d, d), -1), ((-d, -d), -1), ((d, -d), 1), ((-d, d), 1))
    for (x, y, spin), ((ex, ey), espin) in zip(frame_rotors("x", ARM), expected):
        assert (x, y, spin) == (pytest.approx(ex), pytest.approx(ey), espin)
    for x, y, _spin in frame_rotors("x", ARM):
        assert math.hypot(x, y) == pytest.approx(ARM)


def test_bad_frame_or_arm_is_a_clear_error():
    with pytest.raises(ValueError, match="frame"):
        frame_rotors("hexa", ARM)
    with pytest.raises(ValueError, match="arm_m"):
        frame_rotors("plus", -1.0)
    with pytest.raises(ValueError, match="rotor 2"):
        Mixer.from_geometry(((1, 0, 1), (0, 1, 0), (-1, 0, 1), (0, -1, -1)), RATIO)
    with pytest.raises(ValueError, match="independent"):
        Mixer.from_geometry(((1, 0, 1), (1, 0, -1), (1, 0, 1), (1, 0, -1)), RATIO)


def test_plus_roll_right_raises_left_motor_and_lowers_right():
    d = deltas(plus(), roll=0.2)
    assert d[3] > 0 and d[1] < 0 and d[0] == 0 and d[2] == 0      # 4 left up, 2 right down
    assert d[3] == pytest.approx(-d[1])


def test_plus_pitch_up_raises_front_motor():
    d = deltas(plus(), pitch=0.2)
    assert d[2] > 0 and d[0] < 0 and d[1] == 0 and d[3] == 0      # 3 front up, 1 back down


def test_plus_yaw_right_raises_the_counter_clockwise_motors():
    # a CCW rotor's drag reaction torque on the body is clockwise seen from above (+yaw, NED)
    d = deltas(plus(), yaw=0.2)
    assert d[1] > 0 and d[3] > 0 and d[0] < 0 and d[2] < 0


def test_x_frame_signs():
    m = quad_x()
    r = deltas(m, roll=0.2)        # left motors (2 rear-left, 3 front-left) up
    assert r[1] > 0 and r[2] > 0 and r[0] < 0 and r[3] < 0
    p = deltas(m, pitch=0.2)       # front motors (1, 3) up
    assert p[0] > 0 and p[2] > 0 and p[1] < 0 and p[3] < 0
    y = deltas(m, yaw=0.2)         # CCW motors (1, 2) up
    assert y[0] > 0 and y[1] > 0 and y[2] < 0 and y[3] < 0


@pytest.mark.parametrize("make", [plus, quad_x])
def test_each_axis_produces_only_its_own_torque(make):
    """Torque from the commanded pattern, computed from the geometry: pure axes, no cross-talk."""
    m = make()
    rotors = frame_rotors("plus" if make is plus else "x", ARM)
    for axis in range(3):
        cmd = [0.0, 0.0, 0.0]
        cmd[axis] = 0.1
        d = deltas(m, *cmd)
        torque = (sum(-y * t for (x, y, s), t in zip(rotors, d)),
                  sum(x * t for (x, y, s), t in zip(rotors, d)),
                  sum(-s * RATIO * t for (x, y, s), t in zip(rotors, d)))
        collective = sum(d)
        assert torque[axis] > 0
        for other in range(3):
            if other != axis:
                assert torque[other] == pytest.approx(0.0, abs=1e-12)
        assert collective == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("make", [plus, quad_x])
def test_unit_command_moves_the_most_effective_motor_by_one(make):
    m = make()
    for axis in range(3):
        cmd = [0.0, 0.0, 0.0]
        cmd[axis] = 0.5
        assert max(abs(v) for v in deltas(m, *cmd)) == pytest.approx(0.5)


def test_collective_alone_is_equal_on_all_motors():
    assert plus().mix(0, 0, 0, 0.42) == pytest.approx((0.42,) * 4)


def test_outputs_stay_in_range():
    m = plus()
    for args in [(3, -2, 5, 0.9), (-1, 0, -1, 0.0), (0, 0, 0, 1.5), (0, 0, 0, -0.3)]:
        assert all(0.0 <= c <= 1.0 for c in m.mix(*args))


def test_saturation_at_full_throttle_shifts_the_collective_and_keeps_roll():
    m = plus()
    out = m.mix(0.3, 0.0, 0.0, 1.0)
    assert out[3] - out[1] == pytest.approx(0.6)              # the full roll differential
    assert max(out) == pytest.approx(1.0)
    assert m.last_status.thrust_used == pytest.approx(0.7)
    assert m.last_status.saturated


def test_saturation_at_zero_throttle_raises_the_collective_for_roll():
    m = plus()
    out = m.mix(-0.2, 0.0, 0.0, 0.0)
    assert out[1] - out[3] == pytest.approx(0.4)
    assert min(out) == pytest.approx(0.0)


def test_yaw_is_reduced_before_roll_and_pitch():
    m = plus()
    out = m.mix(0.4, 0.0, 0.5, 0.5)                 # roll uses motors 2, 4 over 0.8 of the range
    assert out[3] - out[1] == pytest.approx(0.8)     # roll delivered in full
    assert m.last_status.rp_scale == 1.0
    assert 0.0 < m.last_status.yaw_scale < 1.0       # yaw cut to what fits
    assert all(0.0 <= c <= 1.0 for c in out)
    # the remaining yaw keeps its sign: CCW motors (2, 4) above the CW ones (1, 3) on average
    assert out[1] + out[3] > out[0] + out[2]


def test_roll_and_pitch_beyond_the_range_are_scaled_together_keeping_direction():
    m = quad_x()
    out = m.mix(0.9, 0.45, 0.3, 0.5)
    st = m.last_status
    assert st.rp_scale < 1.0 and st.yaw_scale == 0.0
    roll_part = (out[1] + out[2]) - (out[0] + out[3])
    pitch_part = (out[0] + out[2]) - (out[1] + out[3])
    assert roll_part / pitch_part == pytest.approx(2.0)          # the commanded ratio is kept
    assert max(out) == pytest.approx(1.0) and min(out) == pytest.approx(0.0)


def test_nan_never_reaches_the_motors():
    out = plus().mix(math.nan, 0.0, 0.0, 0.5)
    assert out == pytest.approx((0.5,) * 4)
    out = plus().mix(0.0, 0.0, 0.0, math.nan)
    assert out == (0.0,) * 4
