"""Sensor inputs: which messages a profile accepts, and validation of every sample.

A sample that is stale, out of order, NaN or absurd is rejected, counted by reason in
``InputGate.counters``, and never reaches the estimator.

The lockstep handshake (BRIEF, docs/mavlink.md) lives here too, as the verdict on each IMU
sample: a ``time_usec`` equal to the last one is a REPEAT (the SITL resent it because our
answer was late or lost: answer with the last command, do not feed the filter again); the
reset bit (bit 31 of ``fields_updated``) after a SITL restart is a RESET (re-initialise the
estimator rather than reject the samples as out of order); a gap longer than IN_MAX_DT is a
GAP (fed after an estimator re-initialisation, since one predict across it would be wrong).
A sender that restarts its clock without the bit (a flight-control board rebooting mid-flight,
another simulator) is recognised by its samples: one more than ``IN_STALE_S`` older than the
last in-order sample is OLD, as a late datagram is, but the third of such samples in a row, in
order among themselves at the pace of a live stream, is a RESET (counted as ``reboot`` too).
A RESET or GAP whose own sample is refused (NaN, absurd) is carried by the next accepted one.

Profiles:
* ``sitl``: HIL_SENSOR, HIL_OPTICAL_FLOW, DISTANCE_SENSOR, LANDING_TARGET, BATTERY_STATUS.
* ``hardware``: the same plus HIGHRES_IMU / SCALED_IMU (as a flight-control board sends)
  and OPTICAL_FLOW_RAD (as a flow deck sends).  In the sitl profile those are ignored and
  counted as ``ignored_profile``.  The board's ATTITUDE_QUATERNION, HEARTBEAT and acks are
  taken by ``autopilot.services.offboard`` before they reach this gate; LANDING_TARGET comes
  from quad-camera (component 100) on a ground-station link (docs/hardware.md).

The flight clock: ``flight_usec`` is the sample time plus an offset that is raised on every
RESET so that the autopilot's clock keeps counting up across SITL restarts (docs/mavlink.md
Clocks).  Plain floats and ``math`` only: this runs for every sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

__all__ = ["Verdict", "InputLimits", "ImuSample", "FlowSample", "TargetSample", "InputGate", "SampleLoss",
           "PROFILES", "RESET_BIT", "MAG_BITS", "IMU_BITS"]

RESET_BIT = 1 << 31
IMU_BITS = 0x3F          # bits 0-5: x/y/z acc, x/y/z gyro
MAG_BITS = 0x1C0         # bits 6-8: x/y/z mag

SITL_MESSAGES = frozenset({"HIL_SENSOR", "HIL_OPTICAL_FLOW", "DISTANCE_SENSOR", "LANDING_TARGET", "BATTERY_STATUS"})
HARDWARE_MESSAGES = SITL_MESSAGES | {"HIGHRES_IMU", "SCALED_IMU", "OPTICAL_FLOW_RAD"}
PROFILES = {"sitl": SITL_MESSAGES, "hardware": HARDWARE_MESSAGES}
# Sensor messages of another profile: ignored and counted rather than silently dropped.
_SENSOR_MESSAGES = HARDWARE_MESSAGES | {"ATTITUDE_QUATERNION", "SCALED_IMU2", "SCALED_IMU3"}

MAV_SENSOR_ROTATION_PITCH_270 = 25   # DISTANCE_SENSOR orientation: looking down
MAX_JUMP_USEC = 60_000_000           # an IMU time stamp this far past the last one is refused (REJECT, "absurd")
MAV_FRAME_BODY_FRD = 12
# A clock restart without the reset bit: this many samples in a row, each more than IN_STALE_S
# older than the last in-order one and each within IN_MAX_DT after the one before.  A late or
# replayed datagram is one sample (OLD); three in order at the stream's pace are a new clock.
RESTART_RUN = 3


class Verdict(IntEnum):
    NEW = 0       # feed the estimator
    REPEAT = 1    # same time_usec again: answer with the last command only
    RESET = 2     # SITL restarted: re-initialise the estimator, then feed
    GAP = 3       # in order but after a long gap: re-initialise, then feed
    REJECT = 4    # NaN / absurd (answered with the last command, not fed)
    OLD = 5       # out of order (older than the last sample): answered, not fed


# the members as module constants, compared by identity on the sample path (a verdict is always a
# member): an IntEnum class attribute and its == cost ~0.15 us a test, `is` on a global ~0.02
_NEW, _RESET, _GAP = Verdict.NEW, Verdict.RESET, Verdict.GAP


@dataclass(frozen=True, slots=True)
class InputLimits:
    stale_s: float = 0.5
    max_dt_s: float = 0.1
    acc_max: float = 160.0
    gyro_max: float = 35.0
    mag_max: float = 4.0

    @classmethod
    def from_params(cls, p) -> "InputLimits":
        return cls(p["IN_STALE_S"], p["IN_MAX_DT"], p["IN_ACC_MAX"], p["IN_GYRO_MAX"], p["IN_MAG_MAX"])


@dataclass(frozen=True, slots=True)
class ImuSample:
    t_usec: int                       # the sender's time (echoed in the handshake)
    gyro: tuple[float, float, float]  # rad/s body FRD
    accel: tuple[float, float, float]  # specific force m/s^2 body FRD
    mag: tuple[float, float, float] | None  # gauss, None when not updated or refused


@dataclass(frozen=True, slots=True)
class FlowSample:
    integrated_x: float
    integrated_y: float
    integrated_xgyro: float
    integrated_ygyro: float
    integration_time_s: float
    quality: int
    distance: float                   # m along body z, -1 when invalid


@dataclass(frozen=True, slots=True)
class TargetSample:
    angle_x: float
    angle_y: float
    distance: float | None
    heading_q: tuple[float, float, float, float] | None
    size_x: float | None
    size_y: float | None


def _finite3(a: float, b: float, c: float) -> bool:
    return math.isfinite(a) and math.isfinite(b) and math.isfinite(c)


class InputGate:
    """Validates the sensor stream; see the module doc."""

    COUNTER_NAMES = ("imu_accepted", "repeated", "out_of_order", "stale", "nan", "absurd", "reset",
                     "reboot", "gap", "ignored_profile", "flow_accepted", "range_accepted", "target_accepted",
                     "battery_accepted", "mag_refused")

    def __init__(self, profile: str = "sitl", limits: InputLimits | None = None):
        if profile not in PROFILES:
            raise ValueError(f"unknown input profile {profile!r} (use {' or '.join(PROFILES)})")
        self.profile = profile
        self.accepted = PROFILES[profile]
        self.limits = limits or InputLimits()
        self.counters = {k: 0 for k in self.COUNTER_NAMES}
        self.last_t_usec: int | None = None    # sender's time of the last in-order IMU sample
        self._last_had_reset = False
        self._offset_usec = 0
        self.flight_usec = 0                    # the autopilot's flight clock
        self._period_usec = 4000                # last in-order IMU period (for the restart offset)
        self._run_first: int | None = None      # a restart without the bit: first and latest sample
        self._run_last = 0                      # of the run of much older samples, and its length
        self._run_len = 0
        self.restarted_unflagged = False        # the last RESET was a restart without the bit
        self._pending = Verdict.NEW             # a RESET / GAP whose sample was refused (NaN, absurd)
        self.loss = SampleLoss()                # IMU samples missing on the link (FS_LINK_PCT)

    # --- profile
    def wants(self, msg_type: str) -> bool:
        """True if this profile takes the message; counts sensor messages it ignores."""
        if msg_type in self.accepted:
            return True
        if msg_type in _SENSOR_MESSAGES:
            self.counters["ignored_profile"] += 1
        return False

    @property
    def flight_s(self) -> float:
        return self.flight_usec * 1e-6

    def clock(self) -> tuple[int | None, int]:
        """What the aiding checks read of the IMU stream: (last sample's time, flight clock)."""
        return self.last_t_usec, self.flight_usec

    def gate_as_of(self, clock: tuple[int | None, int], msgs, handle) -> None:
        """``handle(msg)`` for each of ``msgs`` with the aiding checks (stale, the range's
        flight time) as they were at ``clock`` (from ``clock()``): frames received before a
        sample and read after it, judged as if read before; the clock is restored after."""
        now = self.last_t_usec, self.flight_usec
        self.last_t_usec, self.flight_usec = clock
        try:
            for msg in msgs:
                handle(msg)
        finally:
            self.last_t_usec, self.flight_usec = now

    # --- IMU (and the lockstep handshake)
    def imu(self, t_usec: int, acc: tuple[float, float, float], gyro: tuple[float, float, float],
            mag: tuple[float, float, float] | None, fields_updated: int = IMU_BITS | MAG_BITS
            ) -> tuple[Verdict, ImuSample | None]:
        """Judge one IMU sample.  ``mag`` is ignored unless the mag bits of ``fields_updated`` are set."""
        c = self.counters
        reset = bool(fields_updated & RESET_BIT)
        last = self.last_t_usec
        if last is not None and t_usec == last:
            c["repeated"] += 1
            return Verdict.REPEAT, None
        run_start = None
        if reset and (last is None or t_usec < last or not self._last_had_reset):
            verdict = Verdict.RESET
        elif last is not None and t_usec < last:
            run_start = self._restart_run(t_usec, last)
            if run_start is None:
                c["out_of_order"] += 1
                return Verdict.OLD, None
            verdict = Verdict.RESET
        elif last is not None and t_usec - last > MAX_JUMP_USEC:
            # hours ahead in one step is no gap but a broken (or hostile) stamp: taking it would
            # fire every flight-clock timer at once and make every later sample look old
            c["absurd"] += 1
            return Verdict.REJECT, None
        elif last is not None and t_usec - last > self.limits.max_dt_s * 1e6:
            verdict = _GAP
        else:
            verdict = _NEW
        # the clock moves on for every in-order sample, accepted or not
        self._run_first = None
        if verdict is _RESET:
            if last is not None:
                # an unflagged restart's first samples were judged OLD: their time passed too
                lead = 0 if run_start is None else t_usec - run_start
                self._offset_usec = self.flight_usec + self._period_usec + lead - t_usec
            self.loss.reset()
            self.restarted_unflagged = run_start is not None
        elif last is not None:
            self._period_usec = min(t_usec - last, 1_000_000)
        self.loss.add(t_usec)
        self.last_t_usec = t_usec
        self._last_had_reset = reset
        self.flight_usec = t_usec + self._offset_usec
        pending = self._pending
        if pending is not _NEW and (pending is _RESET or (pending is _GAP and verdict is _NEW)):
            verdict = pending                   # the re-initialisation is still owed
        ax, ay, az = acc
        gx, gy, gz = gyro
        # _finite3 of both, in one expression (every sample): v - v is 0.0 for a finite v and NaN
        # for an infinite or NaN one, so the sum is 0.0 iff all six are finite
        if (ax - ax) + (ay - ay) + (az - az) + (gx - gx) + (gy - gy) + (gz - gz) != 0.0:
            c["nan"] += 1
            self._owe(verdict)
            return Verdict.REJECT, None
        lim = self.limits
        if ax * ax + ay * ay + az * az > lim.acc_max * lim.acc_max or gx * gx + gy * gy + gz * gz > lim.gyro_max * lim.gyro_max:
            c["absurd"] += 1
            self._owe(verdict)
            return Verdict.REJECT, None
        self._pending = _NEW
        if mag is not None and fields_updated & MAG_BITS == MAG_BITS:
            mx, my, mz = mag
            if (mx - mx) + (my - my) + (mz - mz) != 0.0 or mx * mx + my * my + mz * mz > lim.mag_max * lim.mag_max \
                    or mx * mx + my * my + mz * mz == 0.0:
                c["mag_refused"] += 1
                mag = None
        else:
            mag = None
        if verdict is _RESET:
            c["reset"] += 1
            if self.restarted_unflagged:
                c["reboot"] += 1
        elif verdict is _GAP:
            c["gap"] += 1
        c["imu_accepted"] += 1
        return verdict, ImuSample(t_usec, (gx, gy, gz), (ax, ay, az), mag)

    def _owe(self, verdict: Verdict) -> None:
        """A RESET / GAP sample was refused: the next accepted one carries it (the clock has moved
        to the new time base, so without it the estimator would never be re-initialised)."""
        if verdict == Verdict.RESET or self._pending == Verdict.NEW:
            self._pending = verdict

    def _restart_run(self, t_usec: int, last: int) -> int | None:
        """An out-of-order sample without the reset bit: when it completes a restart run
        (RESTART_RUN samples in a row, each more than IN_STALE_S older than ``last``, in order
        among themselves within IN_MAX_DT of each other), the run's first time; else None.
        Any other sample ends the run."""
        lim = self.limits
        if last - t_usec <= lim.stale_s * 1e6:
            self._run_first = None                  # a late datagram: no restart
            return None
        first = self._run_first
        if first is not None and 0 < t_usec - self._run_last <= lim.max_dt_s * 1e6:
            self._run_last = t_usec
            self._run_len += 1
        elif first is not None and t_usec == self._run_last:
            return None                             # the same sample again: neither on nor off
        else:
            self._run_first = self._run_last = t_usec
            self._run_len = 1
        return self._run_first if self._run_len >= RESTART_RUN else None

    # --- aiding sensors
    def _stale(self, t_usec: int) -> bool:
        """An aiding sample stamped with the sender's clock: too old (or from the future)
        against the latest IMU sample.  A zero stamp means "not stamped"."""
        last = self.last_t_usec
        if not t_usec or last is None:
            return False
        age = (last - t_usec) * 1e-6
        if age > self.limits.stale_s or age < -self.limits.stale_s:
            self.counters["stale"] += 1
            return True
        return False

    def flow(self, t_usec: int, integrated_x: float, integrated_y: float, integrated_xgyro: float,
             integrated_ygyro: float, integration_time_us: int, quality: int, distance: float) -> FlowSample | None:
        """HIL_OPTICAL_FLOW / OPTICAL_FLOW_RAD.  quality 0 passes (the sensor is alive; the
        estimator ignores the reading)."""
        c = self.counters
        if not (_finite3(integrated_x, integrated_y, integrated_xgyro) and math.isfinite(integrated_ygyro)
                and math.isfinite(distance)):
            c["nan"] += 1
            return None
        if self._stale(t_usec):
            return None
        if not 0 < integration_time_us <= 500_000 or not 0 <= quality <= 255 or distance > 100.0 \
                or max(abs(integrated_x), abs(integrated_y), abs(integrated_xgyro), abs(integrated_ygyro)) > 20.0:
            c["absurd"] += 1
            return None
        c["flow_accepted"] += 1
        return FlowSample(integrated_x, integrated_y, integrated_xgyro, integrated_ygyro,
                          integration_time_us * 1e-6, int(quality), distance if distance > 0.0 else -1.0)

    def range(self, t_boot_ms: int, current_cm: int, min_cm: int, max_cm: int, orientation: int,
              signal_quality: int = 100) -> tuple[bool, float | None]:
        """DISTANCE_SENSOR -> (alive, distance in m or None when this reading is invalid).

        Only the downward sensor counts.  Out of its own min/max or signal quality 0 is a
        live sensor without a reading (e.g. too close to the floor on the ground).
        """
        c = self.counters
        if orientation != MAV_SENSOR_ROTATION_PITCH_270:
            return False, None
        if self._stale(t_boot_ms * 1000):
            return False, None
        if max_cm <= 0 or min_cm < 0 or min_cm > max_cm:
            c["absurd"] += 1
            return False, None
        c["range_accepted"] += 1
        if signal_quality == 0 or not min_cm <= current_cm <= max_cm:
            return True, None
        return True, current_cm * 0.01

    def target(self, t_usec: int, angle_x: float, angle_y: float, distance: float, size_x: float, size_y: float,
               q, position_valid: int, frame: int) -> TargetSample | None:
        """LANDING_TARGET from the camera (BRIEF convention)."""
        c = self.counters
        if not (math.isfinite(angle_x) and math.isfinite(angle_y)):
            c["nan"] += 1
            return None
        if self.profile == "sitl" and self._stale(t_usec):
            return None
        if abs(angle_x) >= 1.5 or abs(angle_y) >= 1.5:
            c["absurd"] += 1
            return None
        dist = distance if math.isfinite(distance) and 0.0 < distance < 100.0 else None
        sx = size_x if math.isfinite(size_x) and 0.0 < size_x < 3.2 else None
        sy = size_y if math.isfinite(size_y) and 0.0 < size_y < 3.2 else None
        heading = None
        if position_valid and frame == MAV_FRAME_BODY_FRD and q is not None and len(q) == 4:
            w, x, y, z = q
            w, x, y, z = float(w), float(x), float(y), float(z)     # (no generator a camera frame)
            n2 = w * w + x * x + y * y + z * z
            if math.isfinite(n2) and 0.5 < n2 < 1.5:
                heading = (w, x, y, z)
        c["target_accepted"] += 1
        return TargetSample(angle_x, angle_y, dist, heading, sx, sy)

    def battery(self, voltage_mv: int, remaining_pct: int) -> tuple[float, float] | None:
        """BATTERY_STATUS -> (voltage V or NaN, remaining % or NaN)."""
        volts = voltage_mv * 1e-3 if 0 < voltage_mv < 65535 else math.nan
        pct = float(remaining_pct) if 0 <= remaining_pct <= 100 else math.nan
        if math.isnan(volts) and math.isnan(pct):
            self.counters["absurd"] += 1
            return None
        self.counters["battery_accepted"] += 1
        return volts, pct


class SampleLoss:
    """The fraction of IMU samples that never arrived, per window of the sender's clock.

    Free-running over a lossy link, a lost datagram is a missing ``time_usec``: over each
    window the samples expected are the span divided by the sampling period (the shortest
    interval seen in the window: with anything short of total loss some neighbours arrive
    together) and ``fraction`` is 1 - received / expected of the last complete window.  In
    lockstep nothing is missing (the simulator resends; a lost datagram costs wall time
    only), so this stays 0 there.
    """

    __slots__ = ("window_usec", "fraction", "_start", "_last", "_count", "_period")

    def __init__(self, window_s: float = 1.0):
        self.window_usec = int(window_s * 1e6)
        self.fraction = 0.0
        self.reset()

    def reset(self) -> None:
        self._start = self._last = None
        self._count = 0
        self._period = None

    def add(self, t_usec: int) -> None:
        """One in-order sample (after any verdict but REPEAT / OLD)."""
        last = self._last
        if last is None or t_usec <= last:
            self._start = self._last = t_usec
            self._count = 1
            self._period = None
            return
        dt = t_usec - last
        if self._period is None or dt < self._period:
            self._period = dt
        self._last = t_usec
        self._count += 1
        span = t_usec - self._start
        if span >= self.window_usec:
            expected = span / self._period + 1.0
            self.fraction = max(0.0, 1.0 - self._count / expected)
            self._start = t_usec
            self._count = 1
            self._period = None
