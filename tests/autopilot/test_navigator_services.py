"""Navigator setpoints and the services' pure parts (scheduler, clocks, commands, params, FTP)."""
import math
import struct

import pytest

from autopilot.commander import Mode
from autopilot.estimation.types import NavEstimate, TestRatios
from autopilot.navigator import Navigator, NavigatorConfig, camera_lead, control_input
from autopilot.params import ParamTable
from autopilot.services import commands as cmds
from autopilot.services.ftp import OP_NAK, nak_payload
from autopilot.services.param_service import ParamService
from autopilot.services.telemetry import StreamScheduler, TelemetryClock, statustext_chunks
from mavio.link import mavlink


def est(pos=(0.0, 0.0, -1.0), vel=(0.0, 0.0, 0.0), yaw=0.0, target_rel=(0.0, 0.0), target_vel=(0.0, 0.0),
        target_valid=False, t_usec=0):
    return NavEstimate(t_usec, (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), 0.0, 0.0, yaw, (0.0, 0.0, 0.0),
                       vel, (0.0, 0.0, 0.0), pos, -pos[2], target_rel, target_vel, target_valid, None,
                       0.0 if target_valid else math.inf, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.01, 0.05, 0.05,
                       0.02, 0.05, TestRatios(), True, True, True)


def test_disarmed_or_standby_cuts_thrust():
    nav = Navigator()
    assert nav.setpoint(Mode.STANDBY, True, est(), 0.0, takeoff_height=1.0, range_m=None, last_thrust=None).thrust_cut
    assert nav.setpoint(Mode.HOLD, False, est(), 0.0, takeoff_height=1.0, range_m=None, last_thrust=None).thrust_cut


def test_takeoff_holds_the_start_point_and_reports_done_near_the_height():
    nav = Navigator(NavigatorConfig(takeoff_tol=0.08))
    sp = nav.setpoint(Mode.TAKEOFF, True, est(pos=(0.2, -0.1, -0.05)), 0.0, takeoff_height=1.0, range_m=0.05,
                      last_thrust=0.5)
    assert sp.height_sp == 1.0 and sp.horizontal == "hold" and not nav.takeoff_done
    sp = nav.setpoint(Mode.TAKEOFF, True, est(pos=(0.3, -0.1, -0.5)), 0.5, takeoff_height=1.0, range_m=0.5,
                      last_thrust=0.5)
    assert sp.pos_err_ne == pytest.approx((-0.1, 0.0)) and not nav.takeoff_done
    nav.setpoint(Mode.TAKEOFF, True, est(pos=(0.2, -0.1, -0.93)), 1.0, takeoff_height=1.0, range_m=0.93,
                 last_thrust=0.5)
    assert nav.takeoff_done


def test_hold_keeps_takeoff_height_and_goes_over_a_slow_target_only():
    nav = Navigator()
    nav.setpoint(Mode.TAKEOFF, True, est(), 0.0, takeoff_height=1.2, range_m=1.0, last_thrust=0.5)
    sp = nav.setpoint(Mode.HOLD, True, est(pos=(1.0, 2.0, -1.15)), 0.1, takeoff_height=1.2, range_m=1.1,
                      last_thrust=0.5)
    assert sp.height_sp == 1.2 and sp.pos_err_ne == (0.0, 0.0)
    sp = nav.setpoint(Mode.HOLD, True, est(pos=(1.0, 2.0, -1.2), target_rel=(0.1, -0.05), target_valid=True), 0.2,
                      takeoff_height=1.2, range_m=1.2, last_thrust=0.5)
    assert sp.pos_err_ne == (0.1, -0.05)
    sp = nav.setpoint(Mode.HOLD, True, est(pos=(1.1, 2.0, -1.2), target_rel=(0.5, 0.0), target_vel=(1.0, 0.0),
                                           target_valid=True), 0.3, takeoff_height=1.2, range_m=1.2, last_thrust=0.5)
    assert sp.pos_err_ne == (0.0, 0.0)          # a fast target is not followed in HOLD: hold here


def test_track_feeds_target_velocity_and_frenet_switch():
    cfg = NavigatorConfig(frenet=True, frenet_vmin=0.2)
    nav = Navigator(cfg)
    sp = None
    # a target on a circle of radius 1 m at 1 m/s: Frenet gives yaw along the path and a tilt feed-forward
    for i in range(400):
        t = i * 0.004
        a = t                                    # angular rate 1 rad/s
        tv = (-math.sin(a), math.cos(a))
        sp = nav.setpoint(Mode.TRACK, True, est(target_rel=(0.1, 0.0), target_vel=tv, target_valid=True), t,
                          takeoff_height=1.0, range_m=1.0, last_thrust=0.5)
    assert sp.horizontal == "track" and sp.pos_err_ne == (0.1, 0.0) and sp.height_sp == 1.0
    assert sp.vel_ff_ne == pytest.approx(tv)
    assert sp.yaw_sp == pytest.approx(math.atan2(tv[1], tv[0]), abs=0.1)
    assert sp.attitude_ff is not None and abs(sp.attitude_ff[0]) > 0.02       # banks into the turn
    nav2 = Navigator(NavigatorConfig(frenet=False))
    sp2 = nav2.setpoint(Mode.TRACK, True, est(yaw=0.3, target_vel=(1.0, 0.0), target_valid=True), 0.0,
                        takeoff_height=1.0, range_m=1.0, last_thrust=0.5)
    assert sp2.attitude_ff is None and sp2.yaw_sp == pytest.approx(0.3)


def test_land_descends_and_detects_touchdown_after_its_time():
    nav = Navigator(NavigatorConfig(td_time=0.5, td_thrust_frac=0.7, thr_hover=0.5))
    sp = nav.setpoint(Mode.LAND, True, est(pos=(0, 0, -0.8), vel=(0, 0, 0.3)), 0.0, takeoff_height=1.0,
                      range_m=0.8, last_thrust=0.5)
    assert sp.descend_rate == pytest.approx(0.3) and sp.height_sp is None
    t = 0.0
    for i in range(150):                 # on the floor, low thrust, range below its minimum
        t = 0.1 + i * 0.004
        nav.setpoint(Mode.LAND, True, est(pos=(0, 0, -0.02)), t, takeoff_height=1.0, range_m=None, last_thrust=0.2)
        if t < 0.1 + 0.49:
            assert not nav.touchdown
    assert nav.touchdown
    nav2 = Navigator()
    for i in range(300):                 # still at hover thrust: not a touchdown
        nav2.setpoint(Mode.LAND, True, est(pos=(0, 0, -0.02)), i * 0.004, takeoff_height=1.0, range_m=None,
                      last_thrust=0.5)
    assert not nav2.touchdown


def test_control_input_height_up_and_climb_rate():
    ci = control_input(est(pos=(0, 0, -1.3), vel=(0.1, 0.2, -0.4)), 12.0)
    assert ci.height == pytest.approx(1.3) and ci.climb_rate == pytest.approx(0.4) and ci.target_size_px == 12.0


def test_telemetry_clock_follows_flight_then_falls_back_to_wall():
    c = TelemetryClock(stall_s=0.25)
    assert c.tick(10.0, 100.0) == 10.0
    assert c.tick(11.0, 100.01) == pytest.approx(11.0)          # lockstep: flight runs faster than wall
    assert c.tick(11.0, 100.2) == pytest.approx(11.0)           # stalled, not yet for stall_s
    assert c.tick(11.0, 100.5) == pytest.approx(11.3)           # wall fallback
    assert c.tick(11.0, 101.5) == pytest.approx(12.3)
    assert c.tick(0.5, 101.6) >= 12.3                           # never backward (restart)


def test_scheduler_rates_set_interval_and_no_bursts():
    s = StreamScheduler({30: 50.0, 1: 1.0})
    sent = {30: 0, 1: 0}
    t = 0.0
    for i in range(1000):                                        # 1 s at 1 kHz ticks
        t = i * 0.001
        for m in s.due(t):
            sent[m] += 1
    assert sent[30] in (50, 51) and sent[1] == 1
    assert s.set_interval_us(1, 100000) and not s.set_interval_us(999, 1000)
    assert s.due(t + 0.001) == [1]                               # the faster rate takes effect at once
    assert s.set_interval_us(30, -1)
    assert 30 not in s.due(t + 10.0)
    assert s.set_interval_us(30, 0)                              # back to default
    assert s.due(100.0).count(30) == 1 and s.due(100.0) == []    # after a stall: one message, no burst


def test_statustext_chunks_long_texts():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert len(statustext_chunks(mav, 6, "short", 1)) == 1
    parts = statustext_chunks(mav, 4, "x" * 120, 7)
    assert [p.chunk_seq for p in parts] == [0, 1, 2] and all(p.id == 7 for p in parts)


class _Msg:
    def __init__(self, kind, **kw):
        self._kind = kind
        self.__dict__.update(kw)

    def get_type(self):
        return self._kind

    def get_srcSystem(self):
        return 255

    def get_srcComponent(self):
        return 190


def test_command_normalisation_nan_and_int32_max_unset():
    c = cmds.from_int(_Msg("COMMAND_INT", command=22, param1=math.nan, param2=0.0, param3=0.0, param4=math.nan,
                           x=cmds.INT32_MAX, y=5, z=1.5, frame=6))
    assert math.isnan(c.p(5)) and c.p(6) == 5.0 and c.p(7) == 1.5 and c.is_int
    assert cmds.dispatch(c, {}) [0] == cmds.RESULT_UNSUPPORTED

    def boom(_):
        raise RuntimeError("bug")
    result, reason = cmds.dispatch(c, {22: boom})
    assert result == cmds.RESULT_FAILED and "bug" in reason


def test_param_service_refuses_and_reports_old_value():
    t = ParamTable()
    said = []
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    svc = ParamService(t, mav, lambda sev, text: said.append(text))
    out, bcast = svc.handle(_Msg("PARAM_SET", param_id="TKO_HEIGHT", param_value=9.0))
    assert not bcast and out[0].param_value == pytest.approx(1.0) and "outside its range" in said[-1]
    out, bcast = svc.handle(_Msg("PARAM_SET", param_id="MIS_TAKEOFF_ALT", param_value=1.5))
    assert bcast and out[0].param_id == "MIS_TAKEOFF_ALT" and t["TKO_HEIGHT"] == 1.5
    out, _ = svc.handle(_Msg("PARAM_SET", param_id="NO_SUCH", param_value=1.0))
    assert out == [] and "unknown" in said[-1]
    out, _ = svc.handle(_Msg("PARAM_REQUEST_LIST"))
    assert len(out) == len(t) and out[0].param_count == len(t)
    out, _ = svc.handle(_Msg("PARAM_REQUEST_READ", param_id="", param_index=len(t)))
    assert out == []


def test_ftp_nak_echoes_sequence_and_opcode():
    req = struct.pack("<HBBBBBBI", 41, 0, 4, 0, 0, 0, 0, 0) + bytes(239)
    nak = bytes(nak_payload(req))
    seq, session, opcode, size, req_op = struct.unpack_from("<HBBBB", nak)
    assert (seq, opcode, size, req_op) == (42, OP_NAK, 1, 4) and nak[12] == 10 and len(nak) == 251


def _track_on_circle(nav, radius, speed, seconds=3.0, dt=0.004, rel=(0.0, 0.0)):
    """Feed TRACK a target turning right on a circle; return the last setpoint."""
    w = speed / radius
    sp = None
    for k in range(int(seconds / dt)):
        t = k * dt
        tv = (speed * math.cos(w * t), speed * math.sin(w * t))
        sp = nav.setpoint(Mode.TRACK, True, est(target_rel=rel, target_vel=tv, target_valid=True,
                                                yaw=math.atan2(tv[1], tv[0])),
                          t, takeoff_height=1.0, range_m=1.0, last_thrust=0.5)
    return sp, t, w


def test_track_frenet_cutoff_comes_from_the_parameter():
    p = ParamTable()
    assert p["TRK_FRENET_FC"] == NavigatorConfig().frenet_fc
    p.set("TRK_FRENET_FC", 3.0)
    nav = Navigator(NavigatorConfig.from_params(p))
    assert nav.frenet.diff.cutoff_hz == 3.0
    p.set("TRK_FRENET_FC", 9.0)
    nav.configure(NavigatorConfig.from_params(p))
    assert nav.frenet.diff.cutoff_hz == 9.0
    assert nav.frenet.diff.tau == pytest.approx(1.0 / (2 * math.pi * 9.0))


def test_landing_touchdown_thrust_default_agrees_with_the_parameter():
    assert NavigatorConfig().td_thrust_frac == pytest.approx(ParamTable()["LND_TD_THR"], rel=1e-6)
    # every default of the config is the parameter's (REAL32-rounded)
    from_table, plain = NavigatorConfig.from_params(ParamTable()), NavigatorConfig()
    for f in NavigatorConfig.__dataclass_fields__:
        assert getattr(from_table, f) == pytest.approx(getattr(plain, f), rel=1e-6), f


def test_camera_lead_formula():
    g = 9.80665
    # below the free tilt, or switched off: no lead
    assert camera_lead((2.0, 0.0), 1.0 / 0.8, 1.0, g, 1.0, math.radians(15)) == (0.0, 0.0, 1.0)
    assert camera_lead((5.0, 0.0), 1.0 / 0.8, 1.0, g, 0.0, math.radians(15)) == (0.0, 0.0, 1.0)
    assert camera_lead((0.0, 0.0), 0.0, 1.0, g, 1.0, 0.0) == (0.0, 0.0, 1.0)
    # 2 m/s on a 0.8 m lobe: 5 m/s^2 toward the centre (east here)
    dn, de, s = camera_lead((0.0, 5.0), 1.0 / 0.8, 1.0, g, 1.0, math.radians(15))
    d = 1.0 * (5.0 / g - math.tan(math.radians(15)))
    assert dn == pytest.approx(0.0, abs=1e-12) and de == pytest.approx(d)
    assert s == pytest.approx(1.0 - d / 0.8)
    # proportional to the height, never beyond half the radius
    assert camera_lead((0.0, 5.0), 1.0 / 0.8, 1.5, g, 1.0, math.radians(15))[1] == pytest.approx(1.5 * d)
    dn, de, s = camera_lead((0.0, -5.0), 1.0 / 0.8, 1.0, g, 10.0, 0.0)
    assert de == pytest.approx(-0.4) and s == pytest.approx(0.5)


def test_track_lead_moves_the_setpoint_inside_the_turn_and_slows_its_feed_forward():
    radius, speed = 0.8, 2.0
    # a 6 Hz differentiator (its lag, w tau = 0.07 rad, small beside the formula's tolerance)
    plain, t, w = _track_on_circle(Navigator(NavigatorConfig(frenet_fc=6.0)), radius, speed)
    lead_cfg = NavigatorConfig(lead_gain=1.0, lead_tilt=math.radians(15), frenet_fc=6.0)
    led, _, _ = _track_on_circle(Navigator(lead_cfg), radius, speed)
    assert plain.pos_err_ne == (0.0, 0.0)
    # the centre of the right turn is to the right of the velocity: (-sin, cos) of its course
    centre_dir = (-math.sin(w * t), math.cos(w * t))
    off = led.pos_err_ne
    inward = off[0] * centre_dir[0] + off[1] * centre_dir[1]
    across = off[0] * centre_dir[1] - off[1] * centre_dir[0]
    d = 5.0 / 9.80665 - math.tan(math.radians(15))
    # (the differentiator's lag, w tau = 0.07 rad at 6 Hz, turns it a little backwards)
    assert inward == pytest.approx(d, rel=0.05) and abs(across) < 0.1 * d
    scale = 1.0 - d / radius
    assert math.hypot(*led.vel_ff_ne) == pytest.approx(scale * speed, rel=0.05)
    # the smaller circle needs less bank: the roll feed-forward shrinks with the scale
    assert 0.0 < led.attitude_ff[0] < plain.attitude_ff[0]
    assert math.tan(led.attitude_ff[0]) == pytest.approx(scale * math.tan(plain.attitude_ff[0]), rel=0.05)
    # a slow target (bank under the free tilt) is followed exactly as without the lead
    slow_plain, _, _ = _track_on_circle(Navigator(NavigatorConfig(frenet_fc=6.0)), radius, 1.0)
    slow_led, _, _ = _track_on_circle(Navigator(lead_cfg), radius, 1.0)
    assert slow_led == slow_plain
