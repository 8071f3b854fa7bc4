"""The commander: flight modes, arming, pre-arm checks and failsafes (pure logic, no MAVLink).

Like PX4's commander, it owns the vehicle's state (mode, armed) and decides every change:
operator requests (``arm``, ``disarm``, ``takeoff``, ``set_mode``) return a ``Decision``
(accepted, or refused with the reason); ``update`` runs once per IMU sample on the flight
clock and acts on the failsafes and on what the navigator reports (take-off height reached,
touchdown).  Every transition and refusal queues an announcement (severity, text) that the
app sends as STATUSTEXT.

Modes carry PX4's custom-mode numbers (BRIEF: main mode AUTO = 4, sub modes below) so that
MAVSDK, MAVProxy and QGroundControl name them; the vehicle is not PX4.

Clocks: every timer here is on the flight clock ``t`` (seconds of simulated time in
lockstep) passed in by the caller.  The two wall-clock judgements, IMU loss (the IMU *is*
the flight clock, so its absence cannot be timed by it) and ground-station loss, are made
by the app and arrive as ``on_imu_lost`` and ``FlightInputs.gcs_lost``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

__all__ = ["Mode", "LandedState", "Severity", "Decision", "PrearmInputs", "FlightInputs",
           "CommanderConfig", "Commander", "custom_mode", "mode_from_custom", "mode_from_px4",
           "prearm_failures", "PrearmReport", "PX4_MAIN_AUTO", "PX4_SUB_MODE"]


class Mode(IntEnum):
    STANDBY = 0
    TAKEOFF = 1
    HOLD = 2
    TRACK = 3
    LAND = 4


# the members as module constants, compared by identity on the per-sample path (the mode is
# always a member): an IntEnum class attribute and its == cost ~0.15 us a test
_STANDBY, _TAKEOFF, _LAND, _TRACK = Mode.STANDBY, Mode.TAKEOFF, Mode.LAND, Mode.TRACK

PX4_MAIN_AUTO = 4
# PX4 AUTO sub modes: READY 1, TAKEOFF 2, LOITER 3, LAND 6, FOLLOW_TARGET 8
PX4_SUB_MODE = {Mode.STANDBY: 1, Mode.TAKEOFF: 2, Mode.HOLD: 3, Mode.LAND: 6, Mode.TRACK: 8}
_MODE_FROM_SUB = {sub: mode for mode, sub in PX4_SUB_MODE.items()}


def custom_mode(mode: Mode) -> int:
    """HEARTBEAT custom_mode: main << 16 | sub << 24 (PX4's layout)."""
    return (PX4_MAIN_AUTO << 16) | (PX4_SUB_MODE[mode] << 24)


def mode_from_px4(main: int, sub: int) -> Mode | None:
    if main != PX4_MAIN_AUTO:
        return None
    return _MODE_FROM_SUB.get(sub)


def mode_from_custom(value: int) -> Mode | None:
    return mode_from_px4((value >> 16) & 0xFF, (value >> 24) & 0xFF)


class LandedState(IntEnum):
    """MAV_LANDED_STATE values of EXTENDED_SYS_STATE."""
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Severity(IntEnum):
    """MAV_SEVERITY values of STATUSTEXT."""
    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


@dataclass(frozen=True, slots=True)
class Decision:
    accepted: bool
    reason: str = ""


ACCEPTED = Decision(True)


@dataclass(frozen=True, slots=True)
class PrearmInputs:
    imu_rate_hz: float          # measured on the flight clock
    range_age_s: float          # since the last rangefinder message (inf = never)
    flow_age_s: float           # since the last optical-flow message
    estimator_converged: bool
    battery_pct: float          # NaN = unknown (no BATTERY_STATUS yet or -1)
    gyro_norm: float            # latest IMU sample [rad/s]
    accel_norm: float           # [m/s^2]


@dataclass(frozen=True, slots=True)
class FlightInputs:
    t: float                    # flight clock [s]
    range_age_s: float
    flow_age_s: float
    estimator_healthy: bool
    target_valid: bool
    battery_pct: float
    gcs_lost: bool              # a ground station was heard and then fell silent (wall clock)
    takeoff_done: bool          # the navigator: take-off height reached
    touchdown: bool             # the navigator: touchdown detected (already persisted)
    imu_loss: float = 0.0       # fraction of IMU samples lost on the sensor link (last second)


@dataclass(frozen=True, slots=True)
class CommanderConfig:
    takeoff_height: float = 1.0
    takeoff_timeout: float = 15.0
    imu_rate_min: float = 200.0
    rest_gyro: float = 0.1
    rest_acc: float = 0.5
    gravity: float = 9.80665
    arm_bat_pct: float = 30.0
    auto_disarm_s: float = 10.0
    sensor_alive_s: float = 0.5       # pre-arm: range and flow heard within this
    fs_rng_tmo: float = 0.5
    fs_flow_tmo: float = 0.5
    fs_ekf_tmo: float = 0.5
    fs_bat_pct: float = 15.0
    fs_bat_tmo: float = 2.0
    fs_tgt_tmo: float = 1.0
    fs_tgt_land_t: float = 10.0
    fs_gcs_enable: bool = False
    fs_gcs_land_t: float = 10.0
    fs_link_loss: float = 0.2         # sensor link losing this fraction of IMU samples -> HOLD (0 off)
    fs_link_land_t: float = 5.0

    @classmethod
    def from_params(cls, p) -> "CommanderConfig":
        """From an autopilot.params.ParamTable."""
        return cls(takeoff_height=p["TKO_HEIGHT"], takeoff_timeout=p["TKO_TIMEOUT"],
                   imu_rate_min=p["ARM_IMU_RATE"], rest_gyro=p["ARM_REST_GYRO"],
                   rest_acc=p["ARM_REST_ACC"], gravity=p["EKF_GRAV"], arm_bat_pct=p["ARM_BAT_PCT"],
                   auto_disarm_s=p["ARM_AUTO_DISARM"],
                   sensor_alive_s=max(p["FS_RNG_TMO"], p["FS_FLOW_TMO"]),
                   fs_rng_tmo=p["FS_RNG_TMO"], fs_flow_tmo=p["FS_FLOW_TMO"], fs_ekf_tmo=p["FS_EKF_TMO"],
                   fs_bat_pct=p["FS_BAT_PCT"], fs_bat_tmo=p["FS_BAT_TMO"], fs_tgt_tmo=p["FS_TGT_TMO"],
                   fs_tgt_land_t=p["FS_TGT_LAND_T"], fs_gcs_enable=p["FS_GCS_ENABLE"] >= 0.5,
                   fs_gcs_land_t=p["FS_GCS_LAND_T"], fs_link_loss=p["FS_LINK_PCT"] / 100.0,
                   fs_link_land_t=p["FS_LINK_LAND_T"])


def prearm_failures(inp: PrearmInputs, cfg: CommanderConfig) -> tuple[str, ...]:
    """The reasons arming is refused (empty: pre-arm passes).  No target needs to be in view."""
    out = []
    if not inp.imu_rate_hz >= cfg.imu_rate_min:
        out.append(f"IMU rate {inp.imu_rate_hz:.0f} Hz below {cfg.imu_rate_min:.0f} Hz")
    if not inp.range_age_s <= cfg.sensor_alive_s:
        out.append("rangefinder not alive")
    if not inp.flow_age_s <= cfg.sensor_alive_s:
        out.append("optical flow not alive")
    if not inp.estimator_converged:
        out.append("estimator not converged")
    if math.isnan(inp.battery_pct):
        out.append("battery state unknown")
    elif inp.battery_pct < cfg.arm_bat_pct:
        out.append(f"battery {inp.battery_pct:.0f}% below {cfg.arm_bat_pct:.0f}%")
    if not (inp.gyro_norm < cfg.rest_gyro and abs(inp.accel_norm - cfg.gravity) < cfg.rest_acc):
        out.append("vehicle not at rest")
    return tuple(out)


class PrearmReport:
    """When to say why arming would be refused, unasked (ArduPilot's "PreArm:" texts, PX4's
    "Preflight Fail"): a ground station shows the reason before the operator tries to arm.

    Disarmed, a set of failures that has held for ``settle_s`` (start-up convergence is not
    news) is said once, again whenever it changes, and every ``repeat_s`` while it lasts;
    nothing is said while armed or while the checks pass.  Times on the flight clock.
    """

    __slots__ = ("settle_s", "repeat_s", "_since", "_said", "_said_at")

    def __init__(self, settle_s: float = 2.0, repeat_s: float = 30.0):
        self.settle_s = settle_s
        self.repeat_s = repeat_s
        self._since: float | None = None
        self._said: tuple[str, ...] = ()
        self._said_at = -math.inf

    def update(self, failures: tuple[str, ...], armed: bool, t: float) -> str | None:
        """The text to announce now, or None."""
        if armed or not failures:
            self._since, self._said = None, ()
            return None
        if self._since is None:
            self._since = t
        if t - self._since < self.settle_s:
            return None
        if failures == self._said and t - self._said_at < self.repeat_s:
            return None
        self._said, self._said_at = failures, t
        return "pre-arm: " + "; ".join(failures)


class Commander:
    """Mode and arming state machine with failsafes.  See the module doc."""

    def __init__(self, cfg: CommanderConfig | None = None):
        self.cfg = cfg or CommanderConfig()
        self.mode = Mode.STANDBY
        self.armed = False
        self.takeoff_height = self.cfg.takeoff_height
        self.messages: list[tuple[int, str]] = []   # (Severity, text) for STATUSTEXT, drained by the app
        self.imu_lost = False
        self.terminated = False                       # motors cut by the IMU-lost failsafe
        self.last_failsafe: str | None = None
        self._t = 0.0
        self._mode_since = 0.0
        self._armed_since = 0.0
        self._bad_since: dict[str, float | None] = {k: None for k in ("range", "flow", "ekf", "battery")}
        self._latched: set[str] = set()
        self._tgt_lost_since: float | None = None
        self._tgt_hold_since: float | None = None
        self._gcs_hold_since: float | None = None
        self._gcs_was_lost = False
        self._link_hold_since: float | None = None
        self._link_degraded = False

    # ------------------------------------------------------------------ state
    @property
    def in_air(self) -> bool:
        """Armed and flying (any mode but STANDBY)."""
        return self.armed and self.mode is not _STANDBY

    @property
    def landed_state(self) -> LandedState:
        if not self.in_air:
            return LandedState.ON_GROUND
        if self.mode == Mode.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == Mode.LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def custom_mode(self) -> int:
        return custom_mode(self.mode)

    def configure(self, cfg: CommanderConfig) -> None:
        """New parameters (the take-off height follows TKO_HEIGHT until a command sets one)."""
        if self.takeoff_height == self.cfg.takeoff_height:
            self.takeoff_height = cfg.takeoff_height
        self.cfg = cfg

    def announce(self, severity: Severity, text: str) -> None:
        self.messages.append((int(severity), text))

    def drain_messages(self) -> list[tuple[int, str]]:
        out, self.messages = self.messages, []
        return out

    def _refuse(self, what: str, reason: str) -> Decision:
        self.announce(Severity.WARNING, f"{what} refused: {reason}")
        return Decision(False, reason)

    def _enter(self, mode: Mode, why: str, severity: Severity = Severity.INFO) -> None:
        if mode == self.mode:
            return
        old = self.mode
        self.mode = mode
        self._mode_since = self._t
        self._tgt_lost_since = None
        if mode != Mode.HOLD:
            self._tgt_hold_since = None
            self._gcs_hold_since = None
            self._link_hold_since = None
        self.announce(severity, f"{old.name} -> {mode.name}: {why}")

    def _set_armed(self, armed: bool, why: str, severity: Severity = Severity.INFO) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        self._armed_since = self._t
        self.announce(severity, f"{'armed' if armed else 'disarmed'}: {why}")
        if not armed:
            self._enter(Mode.STANDBY, why, severity)
            self._latched.clear()

    # ------------------------------------------------------------------ operator requests
    def arm(self, prearm: tuple[str, ...], *, force: bool = False) -> Decision:
        """Arm if the pre-arm checks passed (``prearm`` = the failures), or with force."""
        if self.armed:
            return ACCEPTED
        if self.imu_lost:
            return self._refuse("arming", "IMU lost")
        if prearm and not force:
            return self._refuse("arming", "pre-arm: " + "; ".join(prearm))
        self.terminated = False
        self.takeoff_height = self.cfg.takeoff_height
        self._set_armed(True, "forced, pre-arm skipped" if force and prearm else "operator")
        return ACCEPTED

    def disarm(self, *, force: bool = False) -> Decision:
        if not self.armed:
            return ACCEPTED
        if self.in_air and not force:
            return self._refuse("disarming", f"in the air ({self.mode.name}); land first or force")
        self._set_armed(False, "forced in the air" if self.in_air else "operator",
                        Severity.CRITICAL if self.in_air else Severity.INFO)
        return ACCEPTED

    def takeoff(self, height: float | None = None) -> Decision:
        """NAV_TAKEOFF: climb to ``height`` above the start (None / NaN: TKO_HEIGHT)."""
        if height is not None and not math.isnan(height):
            if not 0.2 <= height <= 3.0:
                return self._refuse("take-off", f"height {height:g} m outside 0.2..3 m")
        if not self.armed:
            return self._refuse("take-off", "disarmed; arm first")
        if self.in_air:
            if self.mode == Mode.TAKEOFF:
                if height is not None and not math.isnan(height):
                    self.takeoff_height = float(height)
                return ACCEPTED
            return self._refuse("take-off", f"already in the air ({self.mode.name})")
        self.takeoff_height = self.cfg.takeoff_height if height is None or math.isnan(height) else float(height)
        self._enter(Mode.TAKEOFF, f"climbing to {self.takeoff_height:.2f} m")
        return ACCEPTED

    def set_mode(self, mode: Mode, *, target_valid: bool = False) -> Decision:
        """DO_SET_MODE / NAV_LAND / NAV_LOITER_UNLIM / DO_FOLLOW."""
        if mode == self.mode:
            if mode == Mode.TRACK and not target_valid:
                return self._refuse("TRACK", "no target estimate")
            return ACCEPTED
        if mode == Mode.STANDBY:
            if self.in_air:
                return self._refuse("STANDBY", "in the air; use LAND")
            self._enter(Mode.STANDBY, "operator")
            return ACCEPTED
        if mode == Mode.TAKEOFF:
            return self.takeoff(None)
        if not self.armed:
            return self._refuse(mode.name, "disarmed; arm and take off first")
        if mode == Mode.LAND:
            self._enter(Mode.LAND, "operator")
            return ACCEPTED
        if not self.in_air:
            return self._refuse(mode.name, "on the ground; take off first")
        if mode == Mode.TRACK and not target_valid:
            return self._refuse("TRACK", "no target estimate")
        self._enter(mode, "operator")
        return ACCEPTED

    # ------------------------------------------------------------------ wall-clock events
    def on_imu_lost(self) -> None:
        """The app saw no IMU sample for FS_IMU_TMO of wall time."""
        if self.imu_lost:
            return
        self.imu_lost = True
        self.last_failsafe = "imu"
        if self.armed:
            in_air = self.in_air
            self.terminated = in_air
            self._set_armed(False, "IMU lost: flight termination, motors off" if in_air else "IMU lost",
                            Severity.EMERGENCY if in_air else Severity.CRITICAL)
        else:
            self.announce(Severity.CRITICAL, "IMU lost")

    def on_imu_restored(self) -> None:
        if self.imu_lost:
            self.imu_lost = False
            self.announce(Severity.NOTICE, "IMU samples resumed")

    # ------------------------------------------------------------------ per sample
    def _persisted(self, key: str, bad: bool, t: float, timeout: float) -> bool:
        """True once ``bad`` has held for ``timeout`` seconds of flight time."""
        if not bad:
            self._bad_since[key] = None
            self._latched.discard(key)
            return False
        since = self._bad_since[key]
        if since is None:
            self._bad_since[key] = since = t
        return t - since >= timeout

    def _failsafe_land(self, key: str, text: str) -> None:
        if key in self._latched:
            return   # acted once; the operator may take over while the cause persists
        self._latched.add(key)
        self.last_failsafe = key
        if self.mode != Mode.LAND:
            self._enter(Mode.LAND, f"failsafe: {text}", Severity.CRITICAL)
        else:
            self.announce(Severity.CRITICAL, f"failsafe: {text} (already landing)")

    def update(self, inp: FlightInputs) -> None:
        t = inp.t
        self._t = t
        cfg = self.cfg
        if not self.armed:
            return
        if not self.in_air:
            if cfg.auto_disarm_s > 0.0 and t - self._armed_since >= cfg.auto_disarm_s:
                self._set_armed(False, f"no take-off within {cfg.auto_disarm_s:g} s")
            return

        # completions reported by the navigator
        mode = self.mode
        if mode is _TAKEOFF:
            if inp.takeoff_done:
                self._enter(Mode.HOLD, f"take-off complete at {self.takeoff_height:.2f} m")
            elif t - self._mode_since >= cfg.takeoff_timeout:
                self._enter(Mode.HOLD, "take-off timed out", Severity.WARNING)
        elif mode is _LAND and inp.touchdown:
            self._set_armed(False, "touchdown")
            return

        # sensor, estimator and battery failsafes -> LAND
        if self._persisted("range", inp.range_age_s > cfg.fs_rng_tmo, t, 0.0):
            self._failsafe_land("range", "rangefinder lost")
        if self._persisted("flow", inp.flow_age_s > cfg.fs_flow_tmo, t, 0.0):
            self._failsafe_land("flow", "optical flow lost")
        if self._persisted("ekf", not inp.estimator_healthy, t, cfg.fs_ekf_tmo):
            self._failsafe_land("ekf", "estimator unhealthy")
        low = cfg.fs_bat_pct > 0.0 and not math.isnan(inp.battery_pct) and inp.battery_pct < cfg.fs_bat_pct
        if self._persisted("battery", low, t, cfg.fs_bat_tmo):
            self._failsafe_land("battery", f"battery low ({inp.battery_pct:.0f}%)")

        # target lost in TRACK -> HOLD, then LAND after T2 (the mode as the failsafes above left it)
        if self.mode is _TRACK:
            if inp.target_valid:
                self._tgt_lost_since = None
            else:
                if self._tgt_lost_since is None:
                    self._tgt_lost_since = t
                if t - self._tgt_lost_since >= cfg.fs_tgt_tmo:
                    self.last_failsafe = "target"
                    self._enter(Mode.HOLD, f"failsafe: target lost for {cfg.fs_tgt_tmo:g} s", Severity.WARNING)
                    self._tgt_hold_since = t
        elif self.mode == Mode.HOLD and self._tgt_hold_since is not None:
            if inp.target_valid:
                self._tgt_hold_since = None
                self.announce(Severity.NOTICE, "target reacquired; holding (TRACK to resume)")
            elif cfg.fs_tgt_land_t > 0.0 and t - self._tgt_hold_since >= cfg.fs_tgt_land_t:
                self._tgt_hold_since = None
                self._enter(Mode.LAND, f"failsafe: target still lost after {cfg.fs_tgt_land_t:g} s", Severity.CRITICAL)

        # ground-station link lost (judged on the wall clock by the app) -> HOLD, then LAND
        gcs_lost = cfg.fs_gcs_enable and inp.gcs_lost
        if gcs_lost and not self._gcs_was_lost:
            self.last_failsafe = "gcs"
            if self.mode in (Mode.TAKEOFF, Mode.TRACK, Mode.HOLD):
                if self.mode == Mode.HOLD:
                    self.announce(Severity.CRITICAL, "failsafe: ground-station link lost (holding)")
                else:
                    self._enter(Mode.HOLD, "failsafe: ground-station link lost", Severity.CRITICAL)
                self._gcs_hold_since = t
            else:
                self.announce(Severity.CRITICAL, f"ground-station link lost ({self.mode.name} continues)")
        elif not gcs_lost and self._gcs_was_lost:
            self._gcs_hold_since = None
            self.announce(Severity.NOTICE, "ground-station link regained")
        self._gcs_was_lost = gcs_lost
        if (gcs_lost and self.mode == Mode.HOLD and self._gcs_hold_since is not None
                and cfg.fs_gcs_land_t > 0.0 and t - self._gcs_hold_since >= cfg.fs_gcs_land_t):
            self._gcs_hold_since = None
            self._enter(Mode.LAND, f"failsafe: ground-station link still lost after {cfg.fs_gcs_land_t:g} s",
                        Severity.CRITICAL)

        # sensor link degraded (IMU samples lost on the way, free-running) -> HOLD, then LAND.
        # Hysteresis: degraded at fs_link_loss, recovered below half of it.
        self._link_failsafe(t, inp.imu_loss)

    def _link_failsafe(self, t: float, loss: float) -> None:
        cfg = self.cfg
        if cfg.fs_link_loss <= 0.0:
            self._link_degraded = False
            return
        if not self._link_degraded and loss >= cfg.fs_link_loss:
            self._link_degraded = True
            self.last_failsafe = "link"
            text = f"failsafe: sensor link degraded ({100.0 * loss:.0f}% of IMU samples lost)"
            if self.mode in (Mode.TAKEOFF, Mode.TRACK):
                self._enter(Mode.HOLD, text, Severity.CRITICAL)
            elif self.mode == Mode.HOLD:
                self.announce(Severity.CRITICAL, text + "; holding")
            else:
                self.announce(Severity.CRITICAL, text + f"; {self.mode.name} continues")
            self._link_hold_since = t if self.mode == Mode.HOLD else None
        elif self._link_degraded and loss < 0.5 * cfg.fs_link_loss:
            self._link_degraded = False
            self._link_hold_since = None
            self.announce(Severity.NOTICE, f"sensor link recovered ({100.0 * loss:.0f}% of IMU samples lost)")
        if (self._link_degraded and self.mode == Mode.HOLD and self._link_hold_since is not None
                and cfg.fs_link_land_t > 0.0 and t - self._link_hold_since >= cfg.fs_link_land_t):
            self._link_hold_since = None
            self._enter(Mode.LAND, f"failsafe: sensor link still degraded after {cfg.fs_link_land_t:g} s",
                        Severity.CRITICAL)
