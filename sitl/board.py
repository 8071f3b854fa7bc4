"""``quad-sitl --board``: the simulator plays a flight-control board (PX4 or ArduPilot Copter).

A companion computer does not drive a real board's motors; it sends SET_ATTITUDE_TARGET and
the board closes the attitude and rate loops itself.  With ``--board`` the simulator is such a
board on its autopilot link (a serial device, a pseudo-terminal, or UDP), so
``quad-autopilot --profile hardware`` is tested end to end:

* it streams what a board streams, free-running on the simulated clock (a board does not
  lockstep): HEARTBEAT (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 or ARDUPILOTMEGA, its own mode
  numbering), HIGHRES_IMU (the IMU samples averaged over the stream period),
  ATTITUDE_QUATERNION (its own estimate), OPTICAL_FLOW_RAD (the flow deck's samples integrated
  over the period), DISTANCE_SENSOR, BATTERY_STATUS and STATUSTEXT, at rates set with
  SET_MESSAGE_INTERVAL (defaults as PX4's "onboard" MAVLink mode);
* it runs its own attitude estimator (:class:`BoardEstimator`, a complementary filter on
  gyro, accelerometer and magnetometer, as PX4's attitude_estimator_q), whose heading may be
  offset from true north (``--board-heading DEG``: the board's declination setting), so the
  companion must align heading frames;
* it accepts SET_ATTITUDE_TARGET (attitude quaternion, body rates, collective thrust, with the
  type mask) and, in its setpoint mode (PX4 OFFBOARD = main mode 6; Copter GUIDED_NOGPS = 20),
  closes the attitude and rate loops with ``autopilot.control``'s AttitudeControl, RateControl
  and Mixer (the onboard software a board runs) on its own estimate and gyro;
* it answers DO_SET_MODE, COMPONENT_ARM_DISARM and SET_MESSAGE_INTERVAL with COMMAND_ACK, and
  refuses what a board refuses: PX4 does not enter OFFBOARD without a live setpoint stream, no
  board arms outside its setpoint mode here (no RC), none disarms in the air unless forced;
* it refuses setpoints that stop arriving as a board would: after COM_OF_LOSS_T (PX4, 1 s)
  the board leaves OFFBOARD for a failsafe descent (AUTO.LAND) and disarms on the ground;
  after GUID_TIMEOUT (ArduPilot, 3 s) it levels and holds its climb rate at zero until
  setpoints return;
* it disarms by itself as boards do: landed for 2 s after a flight (COM_DISARM_LAND,
  DISARM_DELAY), or 10 s armed without taking off (COM_DISARM_PRFLT).

``--camera-out URL`` sends, per camera frame with a detection, the LANDING_TARGET a camera
node (quad-camera) would send, as system 1 component 100, to the companion's autopilot.

The vertical speed the board's failsafe holds is the simulation's (a board fuses a barometer;
we have no barometer model): the only truth the board uses, and it stays inside the simulator.
"""
from __future__ import annotations

import math
import select
import signal
import sys
import time
from dataclasses import dataclass, field

from autopilot.control import AttitudeControl, ControlParams, Mixer, RateControl
from mavio.link import Link, LinkError, mavlink, open_link

from sitl.lockstep import FreeRunPacer

__all__ = ["BoardConfig", "BoardEstimator", "Board", "BoardRunner", "run_board", "FLAVOURS"]

_S = mavlink
FLAVOURS = ("px4", "ardupilot")
FORCE_MAGIC = 21196
PX4_MANUAL = 1 << 16
PX4_OFFBOARD = 6 << 16
PX4_AUTO_LAND = (4 << 16) | (6 << 24)
COPTER_STABILIZE = 0
COPTER_GUIDED_NOGPS = 20
_TYPEMASK_RATES = 0x07
_TYPEMASK_THROTTLE = 0x40
_TYPEMASK_ATTITUDE = 0x80
_IDLE_WAIT_S = 0.05
_COMP_CAMERA = 100

# Stream rates at start [Hz] (PX4's "onboard" MAVLink mode gives about these); the companion
# raises what it needs with SET_MESSAGE_INTERVAL.
DEFAULT_STREAMS = {
    _S.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _S.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    _S.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    _S.MAVLINK_MSG_ID_OPTICAL_FLOW_RAD: 10.0,
    _S.MAVLINK_MSG_ID_DISTANCE_SENSOR: 10.0,
    _S.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
}


@dataclass(frozen=True, slots=True)
class BoardConfig:
    flavour: str = "px4"
    system: int = 1
    component: int = 1
    heading_offset: float = 0.0        # rad: the board's heading = true heading + this
    setpoint_timeout: float | None = None   # s; None: the flavour's (COM_OF_LOSS_T 1 s, GUID_TIMEOUT 3 s)
    idle_thrust: float = 0.05          # motor command while armed (ESC idle)
    land_speed: float = 0.5            # m/s, PX4's failsafe descent
    hover_thrust: float = 0.5          # initial hover-thrust estimate (MPC_THR_HOVER)
    disarm_land_s: float = 2.0         # landed this long after a flight -> disarm (COM_DISARM_LAND)
    disarm_preflight_s: float = 10.0   # armed this long without taking off -> disarm (COM_DISARM_PRFLT)
    streams: dict = field(default_factory=lambda: dict(DEFAULT_STREAMS))

    def __post_init__(self):
        if self.flavour not in FLAVOURS:
            raise ValueError(f"board flavour must be one of {FLAVOURS}, got {self.flavour!r}")

    @property
    def timeout(self) -> float:
        if self.setpoint_timeout is not None:
            return self.setpoint_timeout
        return 1.0 if self.flavour == "px4" else 3.0


# ---------------------------------------------------------------------- the board's estimator
def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _rot(q, v):
    """R(q) v (body -> NED)."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
            2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
            2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)


def _rot_inv(q, v):
    return _rot((q[0], -q[1], -q[2], -q[3]), v)


def _yaw(q) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class BoardEstimator:
    """A complementary attitude filter as PX4's attitude_estimator_q: gyro integration corrected
    toward gravity (accelerometer) and toward magnetic north (heading only), with a gyro-bias
    integrator.  ``heading_offset`` is the board's declination setting: its heading converges
    to the true heading plus it.  Plain floats."""

    def __init__(self, heading_offset: float = 0.0, w_acc: float = 0.2, w_mag: float = 0.1,
                 w_bias: float = 0.1, bias_max: float = 0.05):
        self.heading_offset = heading_offset
        self.w_acc, self.w_mag, self.w_bias, self.bias_max = w_acc, w_mag, w_bias, bias_max
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.bias = [0.0, 0.0, 0.0]
        self.rates = (0.0, 0.0, 0.0)
        self.initialised = False

    def _init(self, acc, mag) -> bool:
        ax, ay, az = acc
        n = math.sqrt(ax * ax + ay * ay + az * az)
        if n < 1.0:
            return False
        roll = math.atan2(-ay, -az)
        pitch = math.atan2(ax, math.sqrt(ay * ay + az * az))
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        mx, my, mz = mag
        # tilt-compensated magnetic heading
        xh = mx * cp + my * sr * sp + mz * cr * sp
        yh = my * cr - mz * sr
        yaw = math.atan2(-yh, xh) + self.heading_offset
        cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
        c2, s2 = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
        c1, s1 = math.cos(0.5 * roll), math.sin(0.5 * roll)
        self.q = (c1 * c2 * cy + s1 * s2 * sy, s1 * c2 * cy - c1 * s2 * sy,
                  c1 * s2 * cy + s1 * c2 * sy, c1 * c2 * sy - s1 * s2 * cy)
        self.initialised = True
        return True

    def update(self, dt: float, gyro, acc, mag) -> None:
        if not self.initialised:
            if mag is None or not self._init(acc, mag):
                return
        q = self.q
        cx = cy = cz = 0.0
        if mag is not None:
            me = _rot(q, mag)
            err = math.atan2(me[1], me[0]) - self.heading_offset
            err = math.atan2(math.sin(err), math.cos(err))
            kx, ky, kz = _rot_inv(q, (0.0, 0.0, -err))
            cx, cy, cz = kx * self.w_mag, ky * self.w_mag, kz * self.w_mag
        ax, ay, az = acc
        n = math.sqrt(ax * ax + ay * ay + az * az)
        if 0.5 * 9.80665 < n < 1.5 * 9.80665:
            dx, dy, dz = _rot_inv(q, (0.0, 0.0, 1.0))     # predicted "down" in the body
            fx, fy, fz = ax / n, ay / n, az / n            # measured specific force (points "up")
            cx += (dy * fz - dz * fy) * self.w_acc
            cy += (dz * fx - dx * fz) * self.w_acc
            cz += (dx * fy - dy * fx) * self.w_acc
        b = self.bias
        lim = self.bias_max
        b[0] = min(lim, max(-lim, b[0] - cx * self.w_bias * dt))
        b[1] = min(lim, max(-lim, b[1] - cy * self.w_bias * dt))
        b[2] = min(lim, max(-lim, b[2] - cz * self.w_bias * dt))
        gx, gy, gz = gyro[0] - b[0], gyro[1] - b[1], gyro[2] - b[2]
        self.rates = (gx, gy, gz)
        wx, wy, wz = gx + cx, gy + cy, gz + cz
        dq = _qmul(q, (0.0, wx, wy, wz))
        h = 0.5 * dt
        q = (q[0] + dq[0] * h, q[1] + dq[1] * h, q[2] + dq[2] * h, q[3] + dq[3] * h)
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        self.q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


# ---------------------------------------------------------------------- the board
class _Setpoint:
    __slots__ = ("t", "q", "rates", "thrust", "mask")

    def __init__(self, t, q, rates, thrust, mask):
        self.t, self.q, self.rates, self.thrust, self.mask = t, q, rates, thrust, mask


class Board:
    """The board's logic on one simulated IMU tick; I/O through ``mav`` (an encoder)."""

    def __init__(self, cfg: BoardConfig, vehicle, params: ControlParams | None = None, log=None):
        self.cfg = cfg
        self.px4 = cfg.flavour == "px4"
        self.log = log or (lambda text: None)
        p = params or ControlParams()
        self.params = p
        rotors = tuple((r.x, r.y, r.spin) for r in vehicle.airframe.rotors)
        af = vehicle.airframe
        self.mixer = Mixer.from_geometry(rotors, af.k_torque / af.k_thrust)
        self.rate = RateControl()
        for axis, (kp, ki, kd) in enumerate(((p.MC_ROLLRATE_P, p.MC_ROLLRATE_I, p.MC_ROLLRATE_D),
                                             (p.MC_PITCHRATE_P, p.MC_PITCHRATE_I, p.MC_PITCHRATE_D),
                                             (p.MC_YAWRATE_P, p.MC_YAWRATE_I, p.MC_YAWRATE_D))):
            self.rate.set_gains(axis, kp, ki, kd)
        self.rate.set_integrator_limits((p.MC_RR_INT_LIM, p.MC_PR_INT_LIM, p.MC_YR_INT_LIM))
        self.rate.set_derivative_cutoff(p.MC_DTERM_CUTOFF)
        self.rate.set_feed_forward((p.MC_ROLLRATE_FF, p.MC_PITCHRATE_FF, p.MC_YAWRATE_FF))
        self.attitude = AttitudeControl((p.MC_ROLL_P, p.MC_PITCH_P, p.MC_YAW_P), yaw_weight=p.MC_YAW_WEIGHT,
                                        rate_limits=(p.MC_ROLLRATE_MAX, p.MC_PITCHRATE_MAX, p.MC_YAWRATE_MAX))
        self.estimator = BoardEstimator(cfg.heading_offset)
        self.mode = PX4_MANUAL if self.px4 else COPTER_STABILIZE
        self.armed = False
        self.setpoint: _Setpoint | None = None
        self.failsafe = False            # ArduPilot: guided timeout (level, zero climb)
        self.t = 0.0
        self.hover_thrust = cfg.hover_thrust
        self._armed_at = 0.0
        self._airborne = False
        self._landed_since: float | None = None
        self._saturated = False
        self._last_thrust = 0.0
        self._vz_integral = 0.0
        self.motors = (0.0,) * self.mixer.n
        self.counters = {"setpoints": 0, "setpoints_refused": 0, "commands": 0, "failsafes": 0}
        # streams
        self.rates_hz = dict(cfg.streams)
        self._next = {msgid: 0.0 for msgid in self.rates_hz}
        self._imu_sum = [0.0] * 6
        self._imu_n = 0
        self._mag = None
        self._temp = 25.0
        self._flow = None                # accumulated [ix, iy, ixg, iyg, izg, T_us, quality, distance]
        self._range = None
        self._range_new = False
        self._battery = None
        self.outbox: list = []           # (kind, args) encoded by the runner
        self.texts: list[tuple[int, str]] = []

    # ------------------------------------------------------------------ naming
    @property
    def takes_setpoints(self) -> bool:
        return self.mode == (PX4_OFFBOARD if self.px4 else COPTER_GUIDED_NOGPS)

    def mode_name(self, mode: int | None = None) -> str:
        mode = self.mode if mode is None else mode
        if self.px4:
            return {PX4_MANUAL: "MANUAL", PX4_OFFBOARD: "OFFBOARD", PX4_AUTO_LAND: "AUTO.LAND"}.get(mode, str(mode))
        return {COPTER_STABILIZE: "STABILIZE", COPTER_GUIDED_NOGPS: "GUIDED_NOGPS"}.get(mode, str(mode))

    def text(self, severity: int, text: str) -> None:
        self.texts.append((severity, text))
        self.log(f"board: {text}")

    def _set_mode(self, mode: int, why: str) -> None:
        if mode != self.mode:
            self.text(_S.MAV_SEVERITY_INFO, f"mode {self.mode_name(mode)} ({why})")
            self.mode = mode

    def _set_armed(self, armed: bool, why: str) -> None:
        if armed != self.armed:
            self.armed = armed
            self._armed_at = self.t
            self._airborne = False
            self._landed_since = None
            self.rate.reset()
            self.text(_S.MAV_SEVERITY_INFO if armed else _S.MAV_SEVERITY_NOTICE,
                      f"{'armed' if armed else 'disarmed'}: {why}")

    @property
    def stream_alive(self) -> bool:
        sp = self.setpoint
        return sp is not None and self.t - sp.t <= self.cfg.timeout

    # ------------------------------------------------------------------ input from the companion
    def handle(self, msg, reply) -> None:
        """One message from the companion; ``reply(name, *args)`` queues an answer."""
        kind = msg.get_type()
        cfg = self.cfg
        if kind == "SET_ATTITUDE_TARGET":
            if msg.target_system not in (0, cfg.system) or msg.target_component not in (0, cfg.component):
                return
            q = tuple(msg.q)
            vals = (*q, msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust)
            n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
            if not all(math.isfinite(v) for v in vals) or not (msg.type_mask & _TYPEMASK_THROTTLE
                                                                or 0.0 <= msg.thrust <= 1.0) \
                    or not (msg.type_mask & _TYPEMASK_ATTITUDE or 0.8 < n2 < 1.2):
                self.counters["setpoints_refused"] += 1
                return
            if not msg.type_mask & _TYPEMASK_ATTITUDE:
                n = math.sqrt(n2)
                q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
            self.counters["setpoints"] += 1
            self.setpoint = _Setpoint(self.t, q, (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                                      msg.thrust, msg.type_mask)
            if self.failsafe and not self.px4:
                self.failsafe = False
                self.text(_S.MAV_SEVERITY_NOTICE, "guided: attitude targets resumed")
        elif kind == "COMMAND_LONG":
            if msg.target_system not in (0, cfg.system) or msg.target_component not in (0, cfg.component):
                return
            self.counters["commands"] += 1
            result = self._command(msg)
            reply("command_ack", msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _command(self, msg) -> int:
        c = msg.command
        ok, denied = _S.MAV_RESULT_ACCEPTED, _S.MAV_RESULT_DENIED
        if c == _S.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & _S.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return denied
            if self.px4:
                main = int(msg.param2)
                if main == 6:
                    if not self.stream_alive:
                        self.text(_S.MAV_SEVERITY_CRITICAL, "Switching to OFFBOARD rejected: no offboard signal")
                        return denied
                    self._set_mode(PX4_OFFBOARD, "commanded")
                    return ok
                if main == 1:
                    self._set_mode(PX4_MANUAL, "commanded")
                    return ok
                return _S.MAV_RESULT_UNSUPPORTED
            mode = int(msg.param2)
            if mode in (COPTER_GUIDED_NOGPS, COPTER_STABILIZE):
                self._set_mode(mode, "commanded")
                if mode == COPTER_GUIDED_NOGPS:
                    self.failsafe = not self.stream_alive
                return ok
            return _S.MAV_RESULT_UNSUPPORTED
        if c == _S.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0:
                if self.armed:
                    return ok
                if not self.takes_setpoints:
                    self.text(_S.MAV_SEVERITY_CRITICAL, f"Arming denied: {self.mode_name()} needs a pilot (no RC)")
                    return denied
                if self.px4 and not self.stream_alive:
                    self.text(_S.MAV_SEVERITY_CRITICAL, "Arming denied: no offboard signal")
                    return denied
                self._set_armed(True, "commanded")
                return ok
            if msg.param1 == 0.0:
                if self.armed and self._airborne and msg.param2 != FORCE_MAGIC:
                    self.text(_S.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
                    return denied
                self._set_armed(False, "commanded")
                return ok
            return denied
        if c == _S.MAV_CMD_SET_MESSAGE_INTERVAL:
            msgid, interval = int(msg.param1), msg.param2
            if msgid not in DEFAULT_STREAMS:
                return denied
            if interval == 0.0:
                rate = DEFAULT_STREAMS[msgid]
            elif interval < 0.0:
                rate = 0.0
            else:
                rate = min(1e6 / interval, 1000.0)
            self.rates_hz[msgid] = rate
            self._next[msgid] = self.t
            return ok
        return _S.MAV_RESULT_UNSUPPORTED

    # ------------------------------------------------------------------ one tick
    def tick(self, out, dt: float, vertical_speed: float, landed: bool) -> tuple[tuple[float, ...], bool]:
        """Estimator, failsafes, loops and due streams for one IMU tick -> (motors, armed)."""
        self.t = out.time_usec * 1e-6
        h = out.hil_sensor
        imu_ok = bool(h.fields_updated & 0x3F == 0x3F)
        mag = (h.xmag, h.ymag, h.zmag) if h.fields_updated & 0x1C0 == 0x1C0 else None
        if imu_ok:
            self.estimator.update(dt, (h.xgyro, h.ygyro, h.zgyro), (h.xacc, h.yacc, h.zacc), mag)
            s = self._imu_sum
            s[0] += h.xacc
            s[1] += h.yacc
            s[2] += h.zacc
            s[3] += h.xgyro
            s[4] += h.ygyro
            s[5] += h.zgyro
            self._imu_n += 1
        if mag is not None:
            self._mag = mag
        self._temp = h.temperature
        self._collect(out)
        self._supervise(landed)
        motors = self._control(dt, vertical_speed) if self.armed and imu_ok else \
            (self.motors if self.armed else (0.0,) * self.mixer.n)
        self.motors = motors
        self._streams()
        return motors, self.armed

    def _collect(self, out) -> None:
        if out.flow is not None:
            f = out.flow.sample
            acc = self._flow
            if acc is None:
                self._flow = [f.integrated_x, f.integrated_y, f.integrated_xgyro, f.integrated_ygyro,
                              f.integrated_zgyro, f.integration_time_us, f.quality, f.distance]
            else:
                acc[0] += f.integrated_x
                acc[1] += f.integrated_y
                acc[2] += f.integrated_xgyro
                acc[3] += f.integrated_ygyro
                acc[4] += f.integrated_zgyro
                acc[5] += f.integration_time_us
                acc[6] = min(acc[6], f.quality)
                acc[7] = f.distance
        if out.distance is not None:
            self._range = out.distance
            self._range_new = True
        if out.battery is not None:
            self._battery = out.battery.status

    def _supervise(self, landed: bool) -> None:
        cfg = self.cfg
        t = self.t
        if self.takes_setpoints and not self.stream_alive:
            if self.px4:
                self.counters["failsafes"] += 1
                if self.armed:
                    self.text(_S.MAV_SEVERITY_CRITICAL,
                              f"Failsafe: no offboard signal for {cfg.timeout:g} s (COM_OF_LOSS_T): descending")
                    self._set_mode(PX4_AUTO_LAND, "offboard signal lost")
                else:
                    self._set_mode(PX4_MANUAL, "offboard signal lost")
            elif not self.failsafe:
                self.counters["failsafes"] += 1
                self.failsafe = True
                self.text(_S.MAV_SEVERITY_CRITICAL,
                          f"Guided: no attitude target for {cfg.timeout:g} s (GUID_TIMEOUT): level, climb rate 0")
        if not self.armed:
            return
        if not landed:
            self._airborne = True
            self._landed_since = None
        elif self._airborne:
            if self._landed_since is None:
                self._landed_since = t
            elif t - self._landed_since >= cfg.disarm_land_s:
                self._set_armed(False, "landing detected")
                if self.px4 and self.mode == PX4_AUTO_LAND:
                    self._set_mode(PX4_MANUAL, "landed")
        elif t - self._armed_at >= cfg.disarm_preflight_s:
            self._set_armed(False, f"no take-off within {cfg.disarm_preflight_s:g} s")

    def _control(self, dt: float, vertical_speed: float) -> tuple[float, ...]:
        est = self.estimator
        sp = self.setpoint
        following = self.takes_setpoints and self.stream_alive and not self.failsafe and sp is not None
        if following:
            self._vz_integral = 0.0
            if sp.mask & _TYPEMASK_ATTITUDE:
                rates_sp = (0.0, 0.0, 0.0) if sp.mask & _TYPEMASK_RATES == _TYPEMASK_RATES else sp.rates
            else:
                rates_sp = self.attitude.update(sp.q, est.q)
                if not self.px4 and not sp.mask & _TYPEMASK_RATES:
                    # ArduPilot adds the body rates as feed-forward to its attitude target
                    rates_sp = (rates_sp[0] + sp.rates[0], rates_sp[1] + sp.rates[1], rates_sp[2] + sp.rates[2])
            thrust = self._last_thrust if sp.mask & _TYPEMASK_THROTTLE else sp.thrust
            if thrust > 0.2 and not self._saturated:
                # hover-thrust estimate for the failsafe (PX4's hover thrust estimator, crudely)
                self.hover_thrust += 0.002 * (thrust - self.hover_thrust)
        else:
            # failsafe (or no setpoint mode while armed): level at the current heading, hold a climb rate
            yaw = _yaw(est.q)
            q_sp = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
            rates_sp = self.attitude.update(q_sp, est.q)
            vd_sp = self.cfg.land_speed if (self.px4 and self.mode == PX4_AUTO_LAND) else 0.0
            err = vertical_speed - vd_sp              # down positive: sinking too fast -> more thrust
            # PI on the climb rate: the I (0.5 per m/s s: damping ~0.5 with the P on this airframe)
            # takes up the hover-thrust estimate's error within ~1 s, as AC_PosControl's
            # climb-rate loop does; a weaker I (0.1) let the vehicle go on sinking for seconds
            self._vz_integral = min(0.2, max(-0.2, self._vz_integral + 0.5 * err * dt))
            thrust = min(0.9, max(0.0, self.hover_thrust + 0.15 * err + self._vz_integral))
        self._last_thrust = thrust
        torque = self.rate.update(rates_sp, est.rates, dt,
                                  freeze_integral=self._saturated or thrust <= self.params.MPC_THR_MIN)
        motors = self.mixer.mix(torque[0], torque[1], torque[2], thrust)
        st = self.mixer.last_status
        self._saturated = st.rp_scale < 1.0 or st.yaw_scale < 1.0
        idle = self.cfg.idle_thrust
        return tuple(m if m > idle else idle for m in motors)

    # ------------------------------------------------------------------ streams
    def _due(self, msgid: int) -> bool:
        rate = self.rates_hz.get(msgid, 0.0)
        if rate <= 0.0:
            return False
        nxt = self._next[msgid]
        if self.t + 1e-9 < nxt:
            return False
        period = 1.0 / rate
        self._next[msgid] = nxt + period if self.t - nxt < period else self.t + period
        return True

    def _streams(self) -> None:
        ob = self.outbox
        t_us = int(round(self.t * 1e6))
        t_ms = t_us // 1000
        if self._due(_S.MAVLINK_MSG_ID_HEARTBEAT):
            base = _S.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (_S.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            ob.append(("heartbeat", _S.MAV_TYPE_QUADROTOR,
                       _S.MAV_AUTOPILOT_PX4 if self.px4 else _S.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode,
                       _S.MAV_STATE_ACTIVE if self.armed else _S.MAV_STATE_STANDBY))
        if self._imu_n and self._due(_S.MAVLINK_MSG_ID_HIGHRES_IMU):
            n = self._imu_n
            s = self._imu_sum
            mx, my, mz = self._mag if self._mag is not None else (0.0, 0.0, 0.0)
            fields = 0x3F | (0x1C0 if self._mag is not None else 0) | 0x1000
            ob.append(("highres_imu", t_us, s[0] / n, s[1] / n, s[2] / n, s[3] / n, s[4] / n, s[5] / n,
                       mx, my, mz, 0.0, 0.0, 0.0, self._temp, fields))
            self._imu_sum = [0.0] * 6
            self._imu_n = 0
        if self.estimator.initialised and self._due(_S.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            q = self.estimator.q
            r = self.estimator.rates
            ob.append(("attitude_quaternion", t_ms, q[0], q[1], q[2], q[3], r[0], r[1], r[2], (0.0, 0.0, 0.0, 0.0)))
        if self._flow is not None and self._due(_S.MAVLINK_MSG_ID_OPTICAL_FLOW_RAD):
            f = self._flow
            ob.append(("optical_flow_rad", t_us, 0, int(f[5]), f[0], f[1], f[2], f[3], f[4],
                       int(round(self._temp * 100.0)), int(f[6]), 0, f[7]))
            self._flow = None
        if self._range_new and self._due(_S.MAVLINK_MSG_ID_DISTANCE_SENSOR):
            r = self._range
            if r.distance is None:
                current, quality = 0, 0
            else:
                current, quality = int(round(r.distance * 100.0)), 100
            cov = min(254, int(round((r.std * 100.0) ** 2)))
            ob.append(("distance_sensor", t_ms, int(round(r.min_distance * 100.0)), int(round(r.max_distance * 100.0)),
                       current, _S.MAV_DISTANCE_SENSOR_LASER, 0, _S.MAV_SENSOR_ROTATION_PITCH_270, cov, 0.0, 0.0,
                       (0.0, 0.0, 0.0, 0.0), quality))
            self._range_new = False
        if self._battery is not None and self._due(_S.MAVLINK_MSG_ID_BATTERY_STATUS):
            b = self._battery
            mv = max(0, min(65534, b.voltage_mv))
            ob.append(("battery_status", 0, _S.MAV_BATTERY_FUNCTION_ALL, _S.MAV_BATTERY_TYPE_LIPO, 32767,
                       (mv,) + (65535,) * 9, b.current_ca, b.consumed_mah, -1, b.remaining_pct))


# ---------------------------------------------------------------------- the loop
class _Batch:
    __slots__ = ("buf",)

    def __init__(self):
        self.buf = bytearray()

    def write(self, frame) -> None:
        self.buf += frame


class BoardRunner:
    """Free-running loop: the simulation paced at ``speed`` x wall time, the board on its link."""

    def __init__(self, sim, board: Board, link: Link, ctl, *, speed: float = 1.0, saver=None,
                 camera: Link | None = None, clock=time.monotonic):
        self.sim = sim
        self.board = board
        self.link = link
        self.ctl = ctl
        self.speed = speed
        self.saver = saver
        self.camera = camera
        self.clock = clock
        self.stop = False
        self._batch = _Batch()
        self._tick = 0
        self._next_camera_hb = 0.0
        self.wall_start = 0.0
        self.companion_heard = False
        fds = [link.fileno(), ctl.fileno()]
        self._fds = [f for f in fds if f is not None and f >= 0]

    def _reply(self, name: str, *args) -> None:
        getattr(self.link.mav, name + "_send")(*args)

    def _receive(self) -> None:
        for msg in self.link.recv():
            if msg.get_type() == "HEARTBEAT" and not self.companion_heard:
                self.companion_heard = True
                self.ctl.event(f"board: companion heard (system {msg.get_srcSystem()} component "
                               f"{msg.get_srcComponent()})")
            self.board.handle(msg, self._reply)

    def _flush(self) -> None:
        """The tick's messages in one write (one datagram, or one serial write)."""
        board = self.board
        if not board.outbox and not board.texts:
            return
        mav = self.link.mav
        batch = self._batch
        mav.file = batch
        try:
            for item in board.outbox:
                getattr(mav, item[0] + "_send")(*item[1:])
            for severity, text in board.texts:
                mav.statustext_send(severity, text.encode("utf-8")[:50])
        finally:
            mav.file = self.link
        for severity, text in board.texts:
            self.ctl.statustext(severity, f"board: {text}")
        board.outbox.clear()
        board.texts.clear()
        self.link.write(batch.buf)
        batch.buf.clear()

    def _camera(self, out) -> None:
        cam = self.camera
        if cam is None:
            return
        now = self.clock()
        if now >= self._next_camera_hb:
            self._next_camera_hb = now + 1.0
            cam.mav.heartbeat_send(_S.MAV_TYPE_CAMERA, _S.MAV_AUTOPILOT_INVALID, 0, 0, _S.MAV_STATE_ACTIVE)
            cam.recv()   # what the autopilot streams back to a camera is not used
        if out.frame is not None and out.frame.landing_target is not None:
            cam.mav.landing_target_send(out.frame.time_usec, **out.frame.landing_target)

    def _wait(self, timeout: float) -> None:
        if timeout <= 0.0:
            return
        try:
            select.select(self._fds, [], [], min(timeout, _IDLE_WAIT_S))
        except (OSError, ValueError, InterruptedError):
            pass

    def run(self) -> None:
        sim, board, clock = self.sim, self.board, self.clock
        sim.warm()      # the compiled physics loaded before the schedule starts (no stall, no burst)
        self.wall_start = clock()
        pacer = FreeRunPacer(self.speed, self.wall_start, sim.time_s)
        dt = sim.imu_dt
        while not self.stop:
            now = clock()
            wait = pacer.wait_time(sim.time_s, now)
            if wait > 0.0:
                self._wait(wait)
                self._receive()
                self.ctl.poll()
                self.ctl.heartbeats(clock())
                continue
            out = sim.sample()
            self._receive()
            dyn = sim.dynamics
            motors, armed = board.tick(out, dt, dyn.velocity[2], dyn.landed)
            self._flush()
            if self.ctl.has_clients or self.saver is not None:
                url = self.saver.save(out.frame) if (self.saver is not None and out.frame is not None) else ""
                self.ctl.send_tick(out, url)
            self._camera(out)
            sim.advance(motors, armed)
            self._tick += 1
            if self._tick % 8 == 0:
                self.ctl.poll()
                self.ctl.heartbeats(clock())


def run_board(args, sim, vehicle, on_mission, world, log) -> int:
    """``quad-sitl --board FLAVOUR``: open the links, run until a signal; the exit codes of quad-sitl."""
    from sitl.config import ConfigError
    from sitl.link import ControlLink

    cfg = BoardConfig(flavour=args.board, heading_offset=math.radians(args.board_heading))
    board = Board(cfg, vehicle, log=log)
    link = ctl = camera = saver = None
    try:
        link = open_link(args.autopilot, system=cfg.system, component=cfg.component, max_clients=1)
        ctl = ControlLink(args.control, sim.params, on_mission, world.origin, log=log)
        if args.camera_out:
            camera = open_link(args.camera_out, system=cfg.system, component=_COMP_CAMERA)
        if args.save_frames:
            from sitl.app import FrameSaver
            saver = FrameSaver(args.save_frames)
            sim.full_frames = True      # saved frames whole (else only the tracking window is drawn)
    except (LinkError, ConfigError) as exc:
        log(f"cannot start: {exc}")
        for lk in (link, camera):
            if lk is not None:
                lk.close()
        if ctl is not None:
            ctl.close()
        return 2
    runner = BoardRunner(sim, board, link, ctl, speed=args.speed or 1.0, saver=saver, camera=camera)

    def on_signal(signum, frame):
        runner.stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    log(f"board {cfg.flavour} (system {cfg.system}), free-running at {runner.speed:g}x, link {args.autopilot}, "
        f"control {args.control}, heading offset {args.board_heading:g} deg, setpoint timeout {cfg.timeout:g} s")
    code = 0
    try:
        runner.run()
    except Exception:
        import traceback

        log("internal error, stopping:")
        traceback.print_exc()
        code = 1
    finally:
        wall = max(time.monotonic() - runner.wall_start, 1e-9)
        if saver is not None:
            saver.close()
        try:
            ctl.statustext(_S.MAV_SEVERITY_NOTICE, "quad-sitl stopping")
        except Exception:
            pass
        link.close()
        if camera is not None:
            camera.close()
        ctl.close()
        c = board.counters
        log(f"stopped at {sim.time_s:.3f} s simulated in {wall:.1f} s wall ({sim.time_s / wall:.1f}x); "
            f"{c['setpoints']} setpoints ({c['setpoints_refused']} refused), {c['commands']} commands, "
            f"{c['failsafes']} failsafes")
        sys.stderr.flush()
    return code
