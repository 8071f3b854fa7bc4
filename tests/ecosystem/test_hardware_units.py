"""The pure parts of the hardware path: heading-frame alignment and SET_ATTITUDE_TARGET content
(autopilot.hardware), the board's attitude estimator and its command / failsafe logic
(sitl.board), on a real simulation."""
from __future__ import annotations

import math

import pytest

from autopilot.control import quat_from_euler, quat_to_euler
from autopilot.hardware import (ARDUPILOT, PX4, TYPEMASK_ATTITUDE_IGNORE, TYPEMASK_BODY_RATES_IGNORE,
                                attitude_target, board_attitude, board_flavour, board_mode_name,
                                setpoint_custom_mode, takes_setpoints, rotate_yaw, wrap_pi, yaw_of)
from mavio.link import mavlink
from sitl.board import PX4_AUTO_LAND, PX4_MANUAL, PX4_OFFBOARD, Board, BoardConfig, BoardEstimator
from sitl.simulation import Simulation
from sitl.vehicle import load_vehicle
from sitl.world import load_world


@pytest.mark.parametrize("roll,pitch,yaw,d", [(0.1, -0.2, 0.3, 0.35), (-0.3, 0.25, 3.0, 0.5), (0.0, 0.0, -2.0, -1.2)])
def test_rotate_yaw_turns_the_heading_and_keeps_the_tilt(roll, pitch, yaw, d):
    q = quat_from_euler(roll, pitch, yaw)
    r2, p2, y2 = quat_to_euler(rotate_yaw(q, d))
    assert (r2, p2) == pytest.approx((roll, pitch), abs=1e-9)
    assert wrap_pi(y2 - yaw - d) == pytest.approx(0.0, abs=1e-9)
    assert yaw_of(q) == pytest.approx(yaw, abs=1e-12)


def test_attitude_target_masks_and_clamps():
    q = quat_from_euler(0.1, 0.0, 0.2)
    att = attitude_target(q, (0.1, 0.2, 0.3), 0.55, 0.3)
    assert att.type_mask == TYPEMASK_BODY_RATES_IGNORE and att.thrust == 0.55
    assert yaw_of(att.q) == pytest.approx(0.5, abs=1e-9)
    rates = attitude_target(q, (0.1, 0.2, 0.3), 1.7, 0.0, use_rates=True)
    assert rates.type_mask == TYPEMASK_ATTITUDE_IGNORE and rates.thrust == 1.0 and rates.rates == (0.1, 0.2, 0.3)
    assert attitude_target(q, (0.0, 0.0, 0.0), math.nan, 0.0).thrust == 0.0


def test_board_identity_and_modes():
    S = mavlink
    assert board_flavour(S.MAV_TYPE_QUADROTOR, S.MAV_AUTOPILOT_PX4) == PX4
    assert board_flavour(S.MAV_TYPE_QUADROTOR, S.MAV_AUTOPILOT_ARDUPILOTMEGA) == ARDUPILOT
    for t in (S.MAV_TYPE_GCS, S.MAV_TYPE_ONBOARD_CONTROLLER, S.MAV_TYPE_CAMERA):
        assert board_flavour(t, S.MAV_AUTOPILOT_PX4) is None
    assert board_flavour(S.MAV_TYPE_QUADROTOR, S.MAV_AUTOPILOT_INVALID) is None
    assert takes_setpoints(PX4, setpoint_custom_mode(PX4)) and board_mode_name(PX4, 6 << 16) == "OFFBOARD"
    assert not takes_setpoints(PX4, (4 << 16) | (6 << 24)) and board_mode_name(PX4, (4 << 16) | (6 << 24)) == "AUTO.LAND"
    assert takes_setpoints(ARDUPILOT, 20) and board_mode_name(ARDUPILOT, 20) == "GUIDED_NOGPS"
    assert not takes_setpoints(ARDUPILOT, 0)


def test_board_attitude_validation():
    assert board_attitude(10, math.nan, 0, 0, 0, 0, 0, 0) is None
    assert board_attitude(10, 2.0, 0, 0, 0, 0, 0, 0) is None
    a = board_attitude(10, 1.05, 0, 0, 0, 0.1, 0, 0)
    assert a.q == (1.0, 0.0, 0.0, 0.0) and a.t_usec == 10_000 and a.rates == (0.1, 0, 0)


def test_board_estimator_converges_to_gravity_and_to_its_own_heading():
    """Static, tilted, with a gyro bias: roll and pitch converge to the truth, the heading to
    the truth plus the board's offset, the bias is learnt."""
    roll, pitch, yaw = 0.15, -0.1, 0.4
    offset = math.radians(20.0)
    q = quat_from_euler(roll, pitch, yaw)
    w, x, y, z = q
    # R^T v: NED -> body
    def to_body(v):
        vx, vy, vz = v
        return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
                2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
                2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)
    acc = to_body((0.0, 0.0, -9.80665))
    mag = to_body((0.21, 0.0, 0.43))
    bias = (0.01, -0.02, 0.005)
    est = BoardEstimator(heading_offset=offset)
    for _ in range(250 * 120):   # PX4's gains: the heading-bias loop is slow (about 60 s)
        est.update(0.004, bias, acc, mag)
    r2, p2, y2 = quat_to_euler(est.q)
    assert (r2, p2) == pytest.approx((roll, pitch), abs=1e-3)
    assert wrap_pi(y2 - yaw - offset) == pytest.approx(0.0, abs=2e-3)
    assert tuple(est.bias) == pytest.approx(bias, abs=2e-3)


def _decode(build):
    """A message through the real encoder and decoder."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    msg = build(mav)
    buf = msg.pack(mav)
    return mavlink.MAVLink(None).decode(bytearray(buf))


def _command(command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    return _decode(lambda mav: mav.command_long_encode(1, 1, command, 0, *p))


def _setpoint(thrust=0.5, q=(1.0, 0.0, 0.0, 0.0), mask=TYPEMASK_BODY_RATES_IGNORE):
    return _decode(lambda mav: mav.set_attitude_target_encode(0, 1, 1, mask, q, 0.0, 0.0, 0.0, thrust))


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


def _rig(vehicle, flavour):
    sim = Simulation(vehicle, load_world(), 0)
    board = Board(BoardConfig(flavour=flavour), vehicle)
    acks = []

    def reply(name, command, result, *rest):
        acks.append((command, result))

    def tick(n=1):
        for _ in range(n):
            out = sim.sample()
            motors, armed = board.tick(out, sim.imu_dt, sim.dynamics.velocity[2], sim.dynamics.landed)
            sim.advance(motors, armed)
    return sim, board, acks, reply, tick


def test_px4_board_refuses_offboard_without_setpoints_and_arming_outside_it(vehicle):
    S = mavlink
    sim, board, acks, reply, tick = _rig(vehicle, "px4")
    tick(10)
    board.handle(_command(S.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), reply)
    board.handle(_command(S.MAV_CMD_DO_SET_MODE, 1.0, 6.0), reply)
    assert acks == [(S.MAV_CMD_COMPONENT_ARM_DISARM, S.MAV_RESULT_DENIED), (S.MAV_CMD_DO_SET_MODE, S.MAV_RESULT_DENIED)]
    assert board.mode == PX4_MANUAL and not board.armed
    board.handle(_setpoint(thrust=0.0), reply)
    board.handle(_command(S.MAV_CMD_DO_SET_MODE, 1.0, 6.0), reply)
    board.handle(_command(S.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), reply)
    assert acks[-2:] == [(S.MAV_CMD_DO_SET_MODE, S.MAV_RESULT_ACCEPTED),
                         (S.MAV_CMD_COMPONENT_ARM_DISARM, S.MAV_RESULT_ACCEPTED)]
    assert board.mode == PX4_OFFBOARD and board.armed
    # a setpoint with a thrust outside 0..1 or a broken quaternion is refused, not flown
    before = board.counters["setpoints"]
    board.handle(_setpoint(thrust=1.5), reply)
    board.handle(_setpoint(q=(0.0, 0.0, 0.0, 0.0)), reply)
    assert board.counters["setpoints"] == before and board.counters["setpoints_refused"] == 2
    # setpoints stop: COM_OF_LOSS_T later the board leaves OFFBOARD for its failsafe descent
    tick(int(board.cfg.timeout / sim.imu_dt) + 5)
    assert board.mode == PX4_AUTO_LAND
    assert any("no offboard signal" in t for _, t in board.texts)


def test_board_stream_rates_follow_set_message_interval(vehicle):
    S = mavlink
    sim, board, acks, reply, tick = _rig(vehicle, "ardupilot")
    board.handle(_command(S.MAV_CMD_SET_MESSAGE_INTERVAL, float(S.MAVLINK_MSG_ID_HIGHRES_IMU), 4000.0), reply)
    board.handle(_command(S.MAV_CMD_SET_MESSAGE_INTERVAL, float(S.MAVLINK_MSG_ID_ATTITUDE_QUATERNION), -1.0), reply)
    board.handle(_command(S.MAV_CMD_SET_MESSAGE_INTERVAL, 9999.0, 1000.0), reply)
    assert [r for _, r in acks] == [S.MAV_RESULT_ACCEPTED, S.MAV_RESULT_ACCEPTED, S.MAV_RESULT_DENIED]
    tick(250)    # one simulated second
    kinds = [item[0] for item in board.outbox]
    assert 245 <= kinds.count("highres_imu") <= 251
    assert kinds.count("attitude_quaternion") == 0
    assert 1 <= kinds.count("heartbeat") <= 2
    hb = next(item for item in board.outbox if item[0] == "heartbeat")
    assert hb[2] == S.MAV_AUTOPILOT_ARDUPILOTMEGA and hb[4] == 0   # STABILIZE
