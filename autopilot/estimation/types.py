"""Typed values of the estimator: its parameters and its outputs (frozen dataclasses).

Every `EkfParams` field carries ``metadata={"range": (lo, hi), "doc": "..."}`` so the
autopilot can expose it as a MAVLink parameter; `EkfParams.validate()` refuses values
that are not finite or out of range, naming the field.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def _p(default: float, lo: float, hi: float, doc: str):
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True, slots=True)
class EkfParams:
    """Every noise, gate and threshold of the EKF (SI units; std devs unless said)."""

    # --- process noise (continuous-time densities, per sqrt(s)) ---
    gyro_noise: float = _p(0.003, 1e-5, 1.0, "gyro white-noise density (angle random walk) [rad/s/sqrt(Hz)]")
    accel_noise: float = _p(0.05, 1e-4, 10.0, "accelerometer white noise (velocity random walk) [m/s^2/sqrt(Hz)]")
    gyro_bias_rw: float = _p(1e-4, 0.0, 0.1, "gyro bias random walk [rad/s^2/sqrt(Hz)]")
    accel_bias_rw: float = _p(3e-3, 0.0, 1.0, "accelerometer z bias random walk [m/s^3/sqrt(Hz)]")
    target_accel_noise: float = _p(1.0, 0.01, 20.0, "target random-acceleration noise [m/s^2/sqrt(Hz)] (1-2 m/s on a 0.8-1 m radius)")

    # --- initial std devs after the alignment ---
    init_tilt_std: float = _p(math.radians(3.0), 1e-4, 1.0, "roll/pitch std after accelerometer alignment [rad]")
    init_yaw_std: float = _p(0.5, 1e-4, 3.2, "yaw std after magnetometer alignment [rad]")
    init_vel_std: float = _p(0.3, 1e-3, 10.0, "velocity std at start [m/s]")
    init_pos_std: float = _p(0.3, 1e-3, 100.0, "horizontal position std at start [m]")
    init_height_std: float = _p(0.5, 1e-3, 100.0, "height std at start [m]")
    init_gyro_bias_std: float = _p(0.015, 1e-5, 1.0, "gyro bias std at start [rad/s]")
    init_accel_bias_std: float = _p(0.3, 1e-4, 5.0, "accel z bias std at start [m/s^2]")
    init_target_pos_std: float = _p(0.3, 1e-3, 10.0, "target relative position std when first seen [m]")
    init_target_vel_std: float = _p(1.5, 1e-3, 10.0, "target velocity std when first seen [m/s]")
    align_time_s: float = _p(0.1, 0.004, 5.0, "accelerometer averaging time for the initial alignment [s]")

    # --- measurement noise ---
    range_noise: float = _p(0.02, 1e-4, 1.0, "rangefinder distance std [m]")
    range_min: float = _p(0.05, 0.0, 10.0, "rangefinder readings below this are ignored [m]")
    range_max: float = _p(4.0, 0.1, 50.0, "rangefinder readings above this are ignored [m]")
    flow_noise: float = _p(0.05, 1e-4, 5.0, "gyro-compensated flow rate std [rad/s]")
    flow_vel_noise_min: float = _p(0.02, 1e-4, 5.0, "floor of the flow-derived velocity std [m/s]")
    flow_min_quality: float = _p(1.0, 0.0, 255.0, "flow samples below this quality are refused (0 = invalid)")
    mag_heading_noise: float = _p(math.radians(3.0), 1e-4, 1.0, "tilt-compensated magnetic heading std [rad]")
    mag_declination: float = _p(0.0, -math.pi, math.pi, "magnetic declination: true north = magnetic + this [rad]")
    target_angle_noise: float = _p(0.004, 1e-5, 0.2, "camera line-of-sight std (tangent-plane, ~1 px / f) [-]")
    target_depth_rel_noise: float = _p(0.04, 1e-4, 1.0, "relative std of the size-derived depth Z = f L / eps [-]")
    target_heading_noise: float = _p(math.radians(15.0), 1e-3, 3.2, "std of the arrow heading used as target-course measurement [rad]")
    target_heading_min_speed: float = _p(0.3, 0.0, 10.0, "estimated target speed above which its heading measures its course [m/s]")
    fake_vel_noise: float = _p(0.2, 1e-3, 10.0, "std of the zero-velocity fusion used while no flow aids the filter [m/s]")
    fake_vel_interval_s: float = _p(0.04, 0.004, 1.0, "interval of the zero-velocity fusion [s]")
    no_aid_timeout_s: float = _p(0.2, 0.01, 10.0, "no accepted flow for this long starts the zero-velocity fusion [s]")
    ground_height_noise: float = _p(0.05, 1e-3, 1.0, "on the ground with no valid range reading: std of the height-zero fusion [m]")

    # --- innovation gates (per-axis, in standard deviations) ---
    range_gate: float = _p(5.0, 1.0, 100.0, "rangefinder innovation gate [sigma]")
    flow_gate: float = _p(5.0, 1.0, 100.0, "flow innovation gate [sigma]")
    mag_gate: float = _p(5.0, 1.0, 100.0, "magnetic heading innovation gate [sigma]")
    target_gate: float = _p(5.0, 1.0, 100.0, "camera innovation gate [sigma]")
    reset_after_reject_s: float = _p(1.0, 0.05, 60.0, "a kind rejected continuously for this long resets its states [s]")

    # --- target validity ---
    target_timeout_s: float = _p(0.5, 0.01, 10.0, "target is valid only if seen within this time [s]")
    target_std_limit: float = _p(0.3, 0.001, 10.0, "target is valid only if its position std is below this [m]")
    target_reinit_s: float = _p(2.0, 0.05, 60.0, "target unseen this long is re-initialised at its next detection [s]")
    target_delay_max_s: float = _p(0.25, 0.0, 1.0, "a camera measurement captured longer ago than this is refused (the attitude history's span; PX4's EKF2_DELAY_MAX) [s]")

    # --- health and convergence ---
    health_tilt_std: float = _p(math.radians(5.0), 1e-4, 1.0, "healthy only if tilt std below this [rad]")
    health_vel_std: float = _p(1.0, 1e-3, 10.0, "healthy only if velocity std below this [m/s]")
    health_height_std: float = _p(1.0, 1e-3, 100.0, "healthy only if height std below this [m]")
    conv_tilt_std: float = _p(math.radians(2.0), 1e-4, 1.0, "converged only if tilt std below this [rad]")
    conv_yaw_std: float = _p(math.radians(5.0), 1e-4, 3.2, "converged only if yaw std below this [rad]")
    conv_gyro_bias_std: float = _p(0.01, 1e-6, 1.0, "converged only if the gyro bias std is below this [rad/s]")
    conv_min_time_s: float = _p(0.5, 0.0, 60.0, "converged only this long after the alignment [s]")

    gravity: float = _p(9.80665, 9.7, 9.9, "gravity [m/s^2]")

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the field if a value is not finite or out of range."""
        for f in fields(self):
            value = getattr(self, f.name)
            lo, hi = f.metadata["range"]
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"EkfParams.{f.name}: {value!r} is not a finite number")
            if not lo <= value <= hi:
                raise ValueError(f"EkfParams.{f.name}: {value!r} is outside its range [{lo}, {hi}]")


@dataclass(frozen=True, slots=True)
class TestRatios:
    """ESTIMATOR_STATUS test ratios (innovation^2 / (gate^2 * S), max over axes; > 1 = rejected)."""

    __test__ = False  # not a pytest class

    vel_ratio: float = 0.0        # optical flow (velocity)
    pos_horiz_ratio: float = 0.0  # camera line of sight (target relative position)
    pos_vert_ratio: float = 0.0   # camera depth from the target size (second height sensor)
    mag_ratio: float = 0.0        # magnetic heading
    hagl_ratio: float = 0.0       # rangefinder
    tas_ratio: float = 0.0        # no airspeed sensor: always 0


@dataclass(frozen=True, slots=True)
class NavEstimate:
    """The estimator's output at one IMU sample (NED / FRD, SI)."""

    t_usec: int
    q: Quat                   # body -> NED, (w, x, y, z)
    roll: float
    pitch: float
    yaw: float
    rates: Vec3               # bias-corrected gyro [rad/s]
    vel_ned: Vec3
    acc_ned: Vec3             # bias-corrected kinematic acceleration, gravity removed
    pos_ned: Vec3
    height: float             # above the floor = -pos_d
    target_rel_ne: Vec2       # target minus vehicle, NED north/east [m]
    target_vel_ne: Vec2
    target_valid: bool
    target_rel_heading: float | None  # arrow heading relative to the body nose, rad (last seen)
    target_age_s: float               # since last accepted detection (inf if never)
    gyro_bias: Vec3
    accel_bias: Vec3          # only z is estimated
    std_attitude: float       # tilt std (roll/pitch) [rad]
    std_yaw: float
    std_vel: float            # norm of the velocity std vector
    std_height: float
    std_target: float         # norm of the target relative position std (NE)
    test_ratios: TestRatios
    healthy: bool
    converged: bool
    aligned: bool


class FlightEstimate:
    """The part of `NavEstimate` the command needs (commander, navigator, cascade), filled in
    place by `Ekf.flight_estimate` on the lockstep critical path: one record per filter,
    reused every sample (no 28-field frozen dataclass built before the command goes out).
    Same names and values as the `NavEstimate` fields; read it within the sample, never
    keep it (the next sample overwrites it)."""

    __slots__ = ("t_usec", "q", "roll", "pitch", "yaw", "rates", "vel_ned", "acc_ned", "pos_ned", "height",
                 "target_rel_ne", "target_vel_ne", "target_valid", "target_rel_heading", "target_age_s",
                 "healthy", "aligned")


@dataclass(frozen=True, slots=True)
class FrenetFrame:
    """Frenet-Serret frame of a path at one point (eqs. 9-12), NED.

    `valid` is False where the frame is undefined (straight line or acceleration parallel
    to the velocity): then only `tangent`, `speed`, `yaw` (and the pitch of the tangent)
    are meaningful, `normal`/`binormal` are None, curvature is 0.
    """

    valid: bool
    speed: float                  # eq. 9
    tangent: Vec3                 # eq. 10
    normal: Vec3 | None           # toward the centre of curvature
    binormal: Vec3 | None
    curvature: float              # |v x a| / |v|^3 [1/m]
    centripetal: Vec3             # v^2 kappa e_n [m/s^2]
    tangential_accel: float       # a . e_t [m/s^2]
    beta: float                   # sideslip (eq. 11)
    alpha: float                  # angle of attack (eq. 11)
    roll: float                   # eq. 12
    pitch: float
    yaw: float
    r_i_r: tuple[Vec3, Vec3, Vec3] | None  # NED -> reference frame matrix (rows), eq. 11


@dataclass(frozen=True, slots=True)
class AttitudeReference:
    """Attitude references from the target's path (eq. 12 used as guidance)."""

    valid: bool                   # False: target too slow for a tangent; yaw is held
    yaw: float                    # along the tangent of the target's path
    roll: float                   # tilt feed-forward for the path's acceleration
    pitch: float
    accel_ne: Vec2                # the feed-forward acceleration (centripetal + tangential)
    curvature: float
    speed: float
