"""The simulated world, stepped in IMU periods: dynamics, wind, battery, sensors, camera, target.

No I/O: :class:`Simulation` is driven by the app (``sitl/app.py``) and by tests alike.

One IMU period at simulated time t (``time_usec``):

1. ``sample()`` returns a :class:`TickOutput` with every message due at t, read from the
   state at t: optical flow, rangefinder, camera frame (rendered, the onboard extractor run
   on it, turned into LANDING_TARGET fields), battery, truth, and the HIL_SENSOR of t (the
   app sends them in that order, HIL_SENSOR last). ``sample()`` is idempotent for a given t
   (a lockstep resend does not draw new noise). With a camera latency the frame of t is a
   frame captured earlier (its ``time_usec``, its pose), rendered in between by
   ``camera_work()`` or at the latest here.
2. ``advance(commands, armed)`` integrates ``physics_hz / imu_hz`` physics steps with the
   motor commands (zero unless ``armed``), the wind sampled once per IMU period (Dryden
   turbulence has no content near 125 Hz, so holding it over 4 ms is exact enough), the
   battery and the target, and moves t on by one IMU period. The motors follow the command
   through the ESC link's delay of N periods (``SIM_SERVO_DELAY``; ``advance`` = ``command``
   + ``step``: the command answered to the sample of tick k drives them from tick k + N on),
   so with N >= 1 the period can run before the autopilot has answered the sample of t.

Streams are scheduled on simulated time: stream k of rate R is due at the first IMU tick at
or after ``k * 1e6 / R`` us, so every stream keeps its rate exactly on average (30 Hz camera
on a 4 ms grid alternates 32 and 36 ms) and everything is due at t = 0.

``SIM_*`` parameters (``sitl.params.SimParams``) act through :meth:`apply_param`, at once.
"""
from __future__ import annotations

import dataclasses
import math
import os
from collections import deque
from dataclasses import dataclass
from time import perf_counter
from typing import Any, Sequence

import numpy as np

from autopilot.vision.extractor import TargetTracker
from autopilot.vision.features import TargetFeatures
from autopilot.vision.landing_target import landing_target_fields
from autopilot.vision.pinhole import down_in_body
from sitl.battery import Battery, BatteryStatus
from sitl.camera import CameraConfig, CameraRenderer, make_floor_texture, run_stages
from sitl.config import ConfigError, load_section
from sitl.dynamics import Multirotor
from sitl.params import SimParams
from sitl.sensors.failure import Failure
from sitl.sensors.flow import FlowConfig, FlowSample, OpticalFlow
from sitl.sensors.imu import Imu, ImuConfig
from sitl.sensors.mag import MagConfig, Magnetometer
from sitl.sensors.rangefinder import Rangefinder, RangefinderConfig
from sitl.target import GroundTarget
from sitl.wind import WindModel
from sitl.world import WorldConfig

__all__ = ["Simulation", "EscConfig", "servo_delay_ticks", "TickOutput", "HilSensorOut", "FlowOut", "RangeOut", "BatteryOut", "FrameOut", "CameraCapture",
           "TruthOut", "ned_to_geodetic", "FIELDS_IMU", "FIELDS_MAG", "FIELDS_TEMPERATURE", "FIELDS_RESET",
           "RESET_PERIOD_US"]

# HIL_SENSOR.fields_updated bits (MAVLink HIL_SENSOR_UPDATED_FLAGS)
FIELDS_IMU = 0x3F            # bits 0-5: x/y/z acc, x/y/z gyro
FIELDS_MAG = 0x1C0           # bits 6-8: x/y/z mag
FIELDS_TEMPERATURE = 0x1000  # bit 12
FIELDS_RESET = 1 << 31       # bit 31: the simulation (re)started: re-initialise
RESET_PERIOD_US = 100_000    # the reset bit is set on the samples of the first 0.1 s

_EARTH_RADIUS = 6378137.0    # WGS-84 equatorial radius [m]
# "1": quad-sitl ticks through the Python models and reads the echo as pymavlink's message, as
# before the compiled tick (sitl.tick): an A/B switch for flights and benchmarks
PYTHON_TICK_ENV = "QUADTRACK_SITL_PYTHON_TICK"


def python_tick_wanted() -> bool:
    """True when $QUADTRACK_SITL_PYTHON_TICK asks for the Python models' tick."""
    return os.environ.get(PYTHON_TICK_ENV, "") not in ("", "0")


# "1": quad-sitl draws the tracking window's frame with OpenCV, as before the compiled window
# pass (sitl.frame_kernel, FRAME9): an A/B switch for flights and benchmarks
OPENCV_WINDOW_ENV = "QUADTRACK_SITL_OPENCV_WINDOW"


# the SIM_* parameters a camera frame is rendered with (apply_param finishes the frames in
# flight before one of them changes)
_CAMERA_SETTINGS = frozenset(("SIM_NOISE_SCALE", "SIM_CAM_FAIL", "SIM_FAIL_BIAS", "SIM_FLOOR_TEX"))


@dataclass(frozen=True, slots=True)
class HilSensorOut:
    time_usec: int
    xacc: float
    yacc: float
    zacc: float
    xgyro: float
    ygyro: float
    zgyro: float
    xmag: float
    ymag: float
    zmag: float
    temperature: float
    fields_updated: int


@dataclass(frozen=True, slots=True)
class FlowOut:
    time_usec: int
    sample: FlowSample


@dataclass(frozen=True, slots=True)
class RangeOut:
    time_usec: int
    distance: float | None      # m along body z; None: no valid reading (out of range, tilted)
    min_distance: float         # m
    max_distance: float         # m
    std: float                  # m, the noise std at this distance (DISTANCE_SENSOR covariance)


@dataclass(frozen=True, slots=True)
class BatteryOut:
    time_usec: int
    status: BatteryStatus


@dataclass(frozen=True, slots=True)
class FrameOut:
    time_usec: int
    index: int                          # 0, 1, 2 ... per rendered frame
    image: Any                          # (H, W, 3) uint8 BGR (the renderer's; copy to keep); only the
                                        # extractor's window is drawn unless Simulation.full_frames;
                                        # None: not drawn, the target out of view (never when full_frames)
    features: TargetFeatures | None     # the onboard extractor's output (None: no detection)
    landing_target: dict | None         # LANDING_TARGET fields (landing_target_send kwargs, no time)
    position: tuple[float, float, float]          # vehicle NED at capture [m]
    quaternion: tuple[float, float, float, float]  # vehicle attitude at capture


@dataclass(frozen=True, slots=True)
class CameraCapture:
    """What a camera frame sees, taken at its capture tick: the frame is rendered from this
    (later, with a camera latency), never from the live state."""
    time_usec: int
    position: tuple[float, float, float]            # vehicle NED [m]
    quaternion: tuple[float, float, float, float]   # vehicle attitude (body -> NED)
    target_position: tuple[float, float, float]     # NED of the arrow's area centroid [m]
    target_heading: float                           # rad from north toward east


class _CameraJob:
    """A captured frame on its way to publication: its stages (a generator, started when the
    first one runs), then the finished frame."""
    __slots__ = ("capture", "publish_us", "stages", "done", "frame")

    def __init__(self, capture: CameraCapture, publish_us: int):
        self.capture = capture
        self.publish_us = publish_us      # the first tick at or after this publishes it
        self.stages = None
        self.done = False
        self.frame: FrameOut | None = None


@dataclass(frozen=True, slots=True)
class TruthOut:
    time_usec: int
    position: tuple[float, float, float]       # vehicle NED [m]
    velocity: tuple[float, float, float]       # NED [m/s]
    quaternion: tuple[float, float, float, float]
    rates: tuple[float, float, float]          # body [rad/s]
    acceleration_ned: tuple[float, float, float]
    specific_force: tuple[float, float, float]  # body FRD [m/s^2], what an ideal accelerometer reads
    euler: tuple[float, float, float]          # roll, pitch, yaw [rad]
    target_position: tuple[float, float, float]  # NED of the arrow's area centroid [m]
    target_velocity: tuple[float, float, float]
    target_heading: float                      # rad from north toward east
    wind: tuple[float, float, float]           # air velocity NED [m/s]
    landed: bool


@dataclass(frozen=True, slots=True)
class TickOutput:
    """Everything due at one IMU tick, in sending order (``hil_sensor`` last)."""
    time_usec: int
    flow: FlowOut | None
    distance: RangeOut | None
    frame: FrameOut | None
    battery: BatteryOut | None
    truth: TruthOut | None
    hil_sensor: HilSensorOut


def ned_to_geodetic(lat0_deg: float, lon0_deg: float, alt0_m: float, n: float, e: float, d: float):
    """Flat-earth (local tangent plane) NED offset to (lat_deg, lon_deg, alt_m); exact to
    millimetres over the few metres of a room."""
    lat = lat0_deg + math.degrees(n / _EARTH_RADIUS)
    lon = lon0_deg + math.degrees(e / (_EARTH_RADIUS * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_m - d


def _section(vehicle, section: str, cls, rate_hz: float, notes: list[str]):
    """A sensor section of the vehicle file (defaults when the file has none, noted in
    ``notes``), its rate replaced by the world's schedule (the vehicle files say so) so the
    noise-per-sample conversion matches the rate the samples really come at."""
    if section in vehicle.raw:
        cfg = load_section(vehicle.raw, vehicle.path, section, cls, kind="vehicle file")
    else:
        cfg = cls()
        notes.append(f"vehicle file {vehicle.path}: no [{section}] section, using its defaults")
    if rate_hz is not None and "rate_hz" in {f.name for f in dataclasses.fields(cls)}:
        try:
            cfg = dataclasses.replace(cfg, rate_hz=float(rate_hz))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"vehicle file {vehicle.path}: [{section}] rate {rate_hz:g} Hz from the world "
                              f"file is not accepted: {exc}") from None
    return cfg


@dataclass(frozen=True, slots=True)
class EscConfig:
    """``[esc]`` of the vehicle file: the link from the flight controller to the ESCs."""
    delay_s: float = dataclasses.field(default=0.0, metadata={
        "range": (0.0, 0.1), "doc": "transport delay of the motor commands [s], in whole IMU periods "
                                    "(SIM_SERVO_DELAY; 0: the command drives the motors in the period it answers)"})


def _esc_section(vehicle) -> EscConfig:
    """The vehicle file's ``[esc]``; a file without one has no delay (no note: it is optional)."""
    if "esc" not in vehicle.raw:
        return EscConfig()
    return load_section(vehicle.raw, vehicle.path, "esc", EscConfig, kind="vehicle file")


def servo_delay_ticks(delay_s: float, imu_dt: float) -> int:
    """A delay in seconds as whole IMU periods: the nearest, at least one when positive."""
    if not delay_s > 0.0:
        return 0
    return max(1, int(round(delay_s / imu_dt)))


class _Stream:
    """A rate on the IMU grid: due at the first tick at or after k * 1e6 / rate."""
    __slots__ = ("rate", "k", "next_us")

    def __init__(self, rate_hz: float):
        self.rate = float(rate_hz)
        self.k = 0
        self.next_us = 0

    def due(self, t_us: int) -> bool:
        if t_us < self.next_us:
            return False
        self.k += 1
        self.next_us = int(math.ceil(self.k * 1e6 / self.rate - 1e-6))
        return True


class Simulation:
    def __init__(self, vehicle, world: WorldConfig, seed: int = 0, params: SimParams | None = None,
                 physics_rate: float | None = None):
        if physics_rate is not None:
            world = world.with_physics_rate(physics_rate)
        self.vehicle = vehicle
        self.world = world
        self.seed = int(seed)
        rates = world.rates
        self.imu_period_us = int(round(1e6 / rates.imu_hz))
        self.imu_dt = self.imu_period_us * 1e-6
        self.substeps = world.physics_steps_per_imu
        self.physics_dt = self.imu_dt / self.substeps
        gravity = world.gravity
        self.field_ned = world.magnetic_field_ned

        self.config_notes: list[str] = []   # what the app should tell the user about the files
        notes = self.config_notes
        streams = np.random.SeedSequence(self.seed).spawn(6)
        gens = [np.random.default_rng(s) for s in streams]
        self.dynamics = Multirotor(vehicle.airframe, gravity)
        self._warm = False           # the compiled physics step is loaded at the first sample
        self.battery = Battery(vehicle.battery)
        self.wind = WindModel(rng=gens[0])
        self.imu = Imu(_section(vehicle, "imu", ImuConfig, rates.imu_hz, notes), gens[1])
        self.mag = Magnetometer(_section(vehicle, "mag", MagConfig, None, notes), gens[2])
        self.rangefinder = Rangefinder(_section(vehicle, "rangefinder", RangefinderConfig, rates.rangefinder_hz, notes),
                                       gens[3])
        self.flow = OpticalFlow(_section(vehicle, "flow", FlowConfig, rates.flow_hz, notes), gens[4])
        cam_cfg = _section(vehicle, "camera", CameraConfig, rates.camera_hz, notes)
        self.intrinsics = cam_cfg.intrinsics()
        self.camera = CameraRenderer(self.intrinsics, world, cam_cfg, rng=gens[5])
        # the onboard extractor in its tracking mode (a window around the last detection;
        # the same features as a full search, at a fraction of the cost: docs/performance.md)
        self._tracker = TargetTracker()
        # True: every frame rendered whole (--save-frames); False: the tracking window only
        self.full_frames = False
        # The camera's latency (the vehicle file's [camera] latency_ms, or SIM_CAM_LAT_MS): a
        # frame captured at tick t is published (its LANDING_TARGET stamped t) at the first tick
        # at or after t + latency; in between it is rendered and searched in stages, by
        # camera_work() in quad-sitl's idle time, and what is left at the publish tick there
        # (docs/sitl.md "The camera's latency"). 0: rendered and published at its capture tick.
        self._camera_cfg = cam_cfg
        self.camera_latency_us = int(round(cam_cfg.latency_ms * 1000.0))
        self._camera_jobs: deque[_CameraJob] = deque()   # captured, not yet published, oldest first
        # True (quad-sitl running two or more ticks ahead, docs/sitl.md "The actuator latency"): a
        # frame due at a tick is not finished in sample() but by finish_sample(), just before that
        # sample goes out; its stages run in the waits meanwhile. The ticks whose frame is held:
        self.publish_later = False
        self._publish_held: deque[int] = deque()
        self.camera_idle_stages = 0  # stages run by camera_work() (idle time), and their seconds
        self.camera_idle_s = 0.0
        self.target_length = world.target_length
        tgt = world.target
        self.target = GroundTarget(tgt.north_m, tgt.east_m, math.radians(tgt.heading_deg), tgt.speed_mps)

        self._flow_stream = _Stream(rates.flow_hz)
        self._range_stream = _Stream(rates.rangefinder_hz)
        self._camera_stream = _Stream(rates.camera_hz)
        self._battery_stream = _Stream(rates.battery_hz)
        self._truth_stream = _Stream(rates.truth_hz)
        self._flow_dt = 1.0 / rates.flow_hz

        self.time_usec = 0
        self.frame_index = 0
        self.frames_skipped = 0      # frames not drawn: the target out of view (_camera_frame)
        self.camera_s = 0.0          # perf_counter seconds spent rendering and extracting (bench)
        self.thrust_scale = [1.0] * len(vehicle.airframe.rotors)
        self.floor_textured = world.floor_textured
        self.camera_bias_px = 0.0
        self.camera_bias_on = False
        self._last: TickOutput | None = None
        # True (quad-sitl in lockstep): a due truth sample (for the ground stations only) is not
        # built in sample() but by complete_truth(), which the app calls once the tick's
        # HIL_SENSOR is out: the same values (the state has not moved), off the critical path
        self.truth_after_send = False
        self._truth_pending = False
        self._last_range: float | None = None
        self._wind_now = self.wind.steady
        self._prepared_us = -1           # prepare(): the time_usec its wind was drawn for
        self._prepared_wind = self._wind_now
        self._zero = (0.0,) * len(vehicle.airframe.rotors)
        # The ESC link's transport delay (SIM_SERVO_DELAY, [esc] delay_s of the vehicle file):
        # commands in the link, stamped with the sample they answer, oldest first, and the one
        # driving the motors now (docs/sitl.md "The actuator latency")
        self._esc_cfg = _esc_section(vehicle)
        self._delay_ticks = 0
        self._commands: deque[tuple[int, Sequence[float], bool]] = deque()
        self._applied: tuple[int, Sequence[float], bool] = (-1, self._zero, False)
        # the compiled tick (sitl.tick), made by warm() when numba is there; False before warm()
        # keeps the Python models (the reference the tests hold it to; $QUADTRACK_SITL_PYTHON_TICK=1)
        self.compiled_tick = not python_tick_wanted()
        self._compiled = None

        self.params = params if params is not None else SimParams(
            {"SIM_TGT_SPEED": tgt.speed_mps, "SIM_FLOOR_TEX": 1.0 if world.floor_textured else 0.0})
        for name, value in self.params.items():
            self.apply_param(name, value)
        self.params.add_listener(self.apply_param)

    # ------------------------------------------------------------------ parameters
    def apply_param(self, name: str, value: float) -> None:
        """Make a ``SIM_*`` value effective now."""
        p = self.params
        if name in _CAMERA_SETTINGS:
            # frames captured before the change are finished now, with the settings of their
            # capture (the same frames whenever their stages would have run: the flight does not
            # depend on the wall clock)
            self.finish_camera_work()
        if name in ("SIM_WIND_N", "SIM_WIND_E", "SIM_WIND_D"):
            self.wind.set_steady(p["SIM_WIND_N"], p["SIM_WIND_E"], p["SIM_WIND_D"])
        elif name == "SIM_GUST":
            self.wind.set_gust(value)
        elif name == "SIM_CAM_LAT_MS":
            # a negative value: the vehicle file's; frames in flight keep their publish ticks
            ms = self._camera_cfg.latency_ms if value < 0.0 else value
            self.camera_latency_us = int(round(ms * 1000.0))
        elif name == "SIM_SERVO_DELAY":
            # a negative value: the vehicle file's; seconds to whole IMU periods, at least one
            # when positive (ArduPilot's SIM_SERVO_DELAY does the same on its loop rate)
            self._delay_ticks = servo_delay_ticks(self._esc_cfg.delay_s if value < 0.0 else value, self.imu_dt)
        elif name == "SIM_NOISE_SCALE":
            for s in (self.imu, self.mag, self.rangefinder, self.flow, self.camera):
                s.noise_scale = value
        elif name == "SIM_IMU_FAIL":
            self.imu.failure = int(value)
        elif name == "SIM_MAG_FAIL":
            self.mag.failure = int(value)
        elif name == "SIM_RNG_FAIL":
            self.rangefinder.failure = int(value)
        elif name == "SIM_FLOW_FAIL":
            self.flow.failure = int(value)
        elif name == "SIM_CAM_FAIL":
            mode = Failure(int(value))
            # The renderer stops or freezes; a camera "bias" shifts the detected features.
            self.camera_bias_on = mode is Failure.BIAS
            self.camera.failure = Failure.NONE if mode is Failure.BIAS else mode
        elif name == "SIM_FAIL_BIAS":
            self.mag.fault_bias = (value, value, value)
            self.rangefinder.fault_bias = value
            self.flow.fault_bias = (value, value)
            self.camera_bias_px = value
        elif name.startswith("SIM_IMU_BIAS_") or name.startswith("SIM_GYR_BIAS_"):
            self.imu.fault_bias = (p["SIM_IMU_BIAS_X"], p["SIM_IMU_BIAS_Y"], p["SIM_IMU_BIAS_Z"],
                                   p["SIM_GYR_BIAS_X"], p["SIM_GYR_BIAS_Y"], p["SIM_GYR_BIAS_Z"])
        elif name.startswith("SIM_MAG_DIST_"):
            self.mag.disturbance_ned = (p["SIM_MAG_DIST_N"], p["SIM_MAG_DIST_E"], p["SIM_MAG_DIST_D"])
        elif name.startswith("SIM_MOT") and name.endswith("_EFF"):
            i = int(name[7]) - 1
            if i < len(self.thrust_scale):
                self.thrust_scale[i] = value
        elif name == "SIM_TGT_SPEED":
            self.target.set_speed(value)
        elif name == "SIM_FLOOR_TEX":
            textured = value >= 0.5
            if textured != self.floor_textured or textured != self.camera.floor_textured:
                self.floor_textured = textured
                self.camera.floor_textured = textured
                self.camera.texture = make_floor_texture(self.camera.cfg, textured)
        # SIM_LOCKSTEP_TMO is the app's; SIM_SEED is read at start.

    # ------------------------------------------------------------------ stepping
    def warm(self) -> None:
        """Load the compiled physics step now (numba's import and cache load take up to a
        second). The app calls this when the autopilot is first heard, before the first
        sample and before a free-running schedule starts: the program answers its ground
        stations sooner, and no autopilot sees a stall between two samples (nor a burst
        that catches up with the schedule after one). ``sample()`` calls it otherwise."""
        if not self._warm:
            from autopilot.vision import extractor
            from sitl import dynamics_kernel

            dynamics_kernel.warm()
            # the extractor's floor-plane moments compiled too (autopilot.vision.moments_kernel):
            # numba is loaded here anyway; a camera node does not pay for it
            extractor.use_compiled_moments()
            # and the renderer's arrow coverage and blend (sitl.arrow_kernel): the same pixels
            from sitl import camera

            camera.use_compiled_arrow()
            # and the tracking window's frame in two compiled calls (sitl.frame_kernel: the pose,
            # then one pass that draws and measures it; its floor texels OpenCV's but for ~1
            # pixel in 20000, docs/sensors-and-camera.md)
            if os.environ.get(OPENCV_WINDOW_ENV, "") in ("", "0"):
                self.camera.use_frame_kernel()
            # and the first call of each OpenCV path a frame and its search take (milliseconds
            # of lazy initialisation): now, not on the first frame drawn, which since frames of
            # an empty view are not drawn comes at take-off, on the critical path
            self.camera.warm_up()
            warm = np.zeros((self.intrinsics.height, self.intrinsics.width, 3), np.uint8)
            warm[100:110, 100:140] = (40, 200, 40)
            extractor.extract_target(warm, intr=self.intrinsics, down_body=(0.0, 0.0, 1.0))
            # and the tick itself: physics, battery, IMU and magnetometer in two compiled calls
            # (sitl.tick_kernel; the Python models with numba off or compiled_tick False)
            if self.compiled_tick:
                from sitl import tick_kernel
                from sitl.tick import CompiledTick

                if tick_kernel.enable():
                    self._compiled = CompiledTick(self, tick_kernel.KERNELS)
            self._warm = True

    @property
    def time_s(self) -> float:
        return self.time_usec * 1e-6

    # ------------------------------------------------------------------ the ESC link's delay
    @property
    def servo_delay_ticks(self) -> int:
        """N, the actuator latency in IMU periods (SIM_SERVO_DELAY): the command answered to the
        sample of tick k drives the motors from tick k + N on (0: from tick k, no delay)."""
        return self._delay_ticks

    def command(self, commands: Sequence[float], armed: bool, time_usec: int | None = None) -> None:
        """The autopilot's command answered to the sample of ``time_usec`` (default: now) enters
        the ESC link: it drives the motors from the IMU period that starts N periods later
        (``step``). Commands come in the order of their samples."""
        self._commands.append((self.time_usec if time_usec is None else time_usec, commands, armed))

    def reset_commands(self) -> None:
        """A new autopilot: the commands still in the ESC link are dropped; the motors are
        disarmed at zero until its first command has come through the link."""
        self._commands.clear()
        self._applied = (-1, self._zero, False)

    def step(self) -> None:
        """Integrate one IMU period with the command the ESC link delivers now: the newest one
        answered to a sample at or before t - N periods; none new: the last one is held (a
        changed N acts at once: a longer delay repeats the last command, a shorter one skips
        the commands it overtakes). With N >= 1 everything this needs is known once the sample
        of t is out, before its echo: the pipelined lockstep (docs/sitl.md)."""
        line = self._commands
        limit = self.time_usec - self._delay_ticks * self.imu_period_us
        while line and line[0][0] <= limit:
            self._applied = line.popleft()
        _, commands, armed = self._applied
        self._period(commands, armed)

    def advance(self, commands: Sequence[float], armed: bool) -> None:
        """Integrate one IMU period with ``commands`` (motor i+1 = commands[i], 0..1), the
        command of the current tick: ``command`` then ``step`` (with N = 0 the motors follow it
        in this period; with N >= 1 it drives them N periods later)."""
        if self._delay_ticks == 0 and not self._commands:
            self._applied = (self.time_usec, commands, armed)
            self._period(commands, armed)
            return
        self.command(commands, armed)
        self.step()

    def _period(self, commands: Sequence[float], armed: bool) -> None:
        """One IMU period with the motor commands given (zero unless ``armed``)."""
        self._truth_pending = False          # a truth of t left out is not built from a later state
        if self._prepared_us == self.time_usec:
            wind = self._prepared_wind       # drawn by prepare() while the autopilot computed
        else:
            wind = self._next_wind()
        self._prepared_us = -1
        self._wind_now = wind
        tick = self._compiled
        if tick is None or not tick.advance(self, commands, armed, wind):
            self._advance_models(commands, armed, wind)
        self.target.step(self.imu_dt)
        self.time_usec += self.imu_period_us

    def _advance_models(self, commands: Sequence[float], armed: bool, wind) -> None:
        """The physics and the battery of one IMU period through the Python models (the
        reference of ``sitl.tick``'s compiled period, and the path when it declines)."""
        dyn = self.dynamics
        n = len(self._zero)
        if armed:
            if len(commands) < n:
                raise ValueError(f"need {n} motor commands, got {len(commands)}")
            cmds = [c if 0.0 <= c <= 1.0 else (0.0 if not c > 0.0 else 1.0) for c in commands[:n]]
        else:
            cmds = self._zero
        battery = self.battery
        ratio = battery.voltage / self.vehicle.airframe.voltage_ref
        scale = self.thrust_scale
        dt = self.physics_dt
        dyn.advance(self.substeps, dt, cmds, wind, scale, ratio)
        battery.step(self.imu_dt, dyn.total_current(battery.voltage, scale))

    def _next_wind(self) -> tuple[float, float, float]:
        """The wind of the coming IMU period: the turbulence advanced at the current airspeed."""
        vn, ve, vd = self.dynamics.velocity
        wind = self._wind_now
        airspeed = math.sqrt((vn - wind[0]) ** 2 + (ve - wind[1]) ** 2 + (vd - wind[2]) ** 2)
        return self.wind.sample(self.imu_dt, airspeed)

    def prepare(self) -> None:
        """Work of the next ``advance`` that does not depend on the motor commands, done now:
        the wind of the coming period (its turbulence filter's coefficients follow the
        airspeed, so they are recomputed nearly every tick). quad-sitl calls this once the
        sample is out, while the autopilot computes the command, so it is off the lockstep's
        critical path. The same draws in the same order, so the same flight; a ``SIM_WIND_*``
        / ``SIM_GUST`` change that arrives after it takes effect one IMU period later."""
        if self._prepared_us != self.time_usec:
            self._prepared_wind = self._next_wind()
            self._prepared_us = self.time_usec

    def sample(self) -> TickOutput:
        """The messages due at the current time (computed once per tick)."""
        last = self._last
        t = self.time_usec
        if last is not None and last.time_usec == t:
            return last
        if not self._warm:
            self.warm()
        dyn = self.dynamics
        q = dyn.quaternion
        height = -dyn.position[2]

        rng_out = None
        if self._range_stream.due(t):
            d = self.rangefinder.sample(max(height, 0.0), q)
            self._last_range = d
            if self.rangefinder.failure is not Failure.STOP:
                c = self.rangefinder.cfg
                std = math.hypot(c.noise_const, c.noise_prop * (d if d is not None else 0.0)) * self.rangefinder.noise_scale
                rng_out = RangeOut(t, d, c.min_range, c.max_range, std)
        flow_out = None
        if self._flow_stream.due(t):
            fs = self.flow.sample(self._flow_dt, dyn.velocity, dyn.rates, q, max(height, 0.0),
                                  self.floor_textured, distance=self._last_range)
            if fs is not None:
                flow_out = FlowOut(t, fs)
        frame_out = None
        jobs = self._camera_jobs
        if self._camera_stream.due(t):
            # the capture: the pose the frame sees, now; its pixels and features may come later
            tgt = self.target
            publish = t + self.camera_latency_us
            if jobs:
                publish = max(publish, jobs[-1].publish_us + self.imu_period_us)   # one a tick, in order
            jobs.append(_CameraJob(CameraCapture(t, dyn.position, q, (tgt.north, tgt.east, 0.0), tgt.heading),
                                   publish))
        held = len(self._publish_held)
        if len(jobs) > held and jobs[held].publish_us <= t:
            if self.publish_later:
                self._publish_held.append(t)     # finish_sample() publishes it (the frame's work meanwhile)
            else:
                frame_out = self._publish_frame()
        bat_out = BatteryOut(t, self.battery.status()) if self._battery_stream.due(t) else None
        truth = None
        self._truth_pending = False
        if self._truth_stream.due(t):
            if self.truth_after_send:
                self._truth_pending = True   # complete_truth(), once the HIL_SENSOR is out
            else:
                truth = self._truth(t)

        fields = FIELDS_TEMPERATURE
        tick = self._compiled
        sensed = tick.sense(self) if tick is not None else None
        if sensed is not None:
            # the IMU and the magnetometer in one compiled call (sitl.tick: no failure injected)
            ax, ay, az, gx, gy, gz, mx, my, mz, temp = sensed
            fields |= FIELDS_IMU | FIELDS_MAG
        else:
            ax, ay, az, gx, gy, gz, mx, my, mz, temp, fields = self._sense_models(dyn, q, fields)
        if t < RESET_PERIOD_US:
            fields |= FIELDS_RESET
        hil = HilSensorOut(t, ax, ay, az, gx, gy, gz, mx, my, mz, temp, fields)
        out = TickOutput(t, flow_out, rng_out, frame_out, bat_out, truth, hil)
        self._last = out
        return out

    def frame_held(self, out: TickOutput) -> bool:
        """True when ``out``'s frame is due but left to ``finish_sample`` (``publish_later``)."""
        return bool(self._publish_held) and out.time_usec in self._publish_held

    def finish_sample(self, out: TickOutput) -> TickOutput:
        """``out`` with its frame when ``publish_later`` held it (the rest of its stages now;
        frames in capture order, so samples are finished in tick order); else ``out``."""
        held = self._publish_held
        if not held or held[0] != out.time_usec:
            return out
        held.popleft()
        done = dataclasses.replace(out, frame=self._publish_frame())
        if self._last is not None and self._last.time_usec == out.time_usec:
            self._last = done
        return done

    def complete_truth(self) -> TickOutput | None:
        """The current tick's output with its truth sample when ``truth_after_send`` left it out
        (built now, from the state at t: call it before ``advance``); what ``sample()`` returns
        from now on. Without a pending truth: the tick's output as it was."""
        last = self._last
        if not self._truth_pending or last is None:
            return last
        self._truth_pending = False
        out = dataclasses.replace(last, truth=self._truth(last.time_usec))
        self._last = out
        return out

    def _sense_models(self, dyn, q, fields: int):
        """The IMU and magnetometer readings through the Python models (the reference of
        ``sitl.tick``'s compiled sample, and the path with a failure or fault bias injected)."""
        imu = self.imu.sample(self.imu_dt, dyn.specific_force, dyn.rates)
        if imu is not None:
            ax, ay, az, gx, gy, gz, temp = imu.ax, imu.ay, imu.az, imu.gx, imu.gy, imu.gz, imu.temperature
            fields |= FIELDS_IMU
        else:
            ax = ay = az = gx = gy = gz = 0.0
            temp = self.imu.temperature
        m = self.mag.sample(q, self.field_ned)
        if m is not None:
            mx, my, mz = m
            fields |= FIELDS_MAG
        else:
            mx = my = mz = 0.0
        return ax, ay, az, gx, gy, gz, mx, my, mz, temp, fields

    # ------------------------------------------------------------------ the camera's frames
    @property
    def camera_work_pending(self) -> bool:
        """True while a captured frame is not yet rendered and searched (``camera_work``)."""
        jobs = self._camera_jobs
        return bool(jobs) and not jobs[-1].done       # frames finish in order: the newest is last

    def camera_work(self) -> bool:
        """Run one stage (a few tens of microseconds: the warp, the arrow, the noise, the
        greenness, the contours, the moments...) of the oldest captured frame not yet finished;
        True while work remains. quad-sitl calls it between polls of its socket while it waits
        for the autopilot's echo, so the frame's work leaves the lockstep's critical path; what
        is not done by the frame's publish tick is finished there (``sample``). The stages read
        only the capture and the camera's own sequential state (its noise stream, the tracker),
        so when they run changes nothing in the frame."""
        for job in self._camera_jobs:
            if not job.done:
                break
        else:
            return False
        t0 = perf_counter()
        self._run_stage(job)
        dt = perf_counter() - t0
        self.camera_s += dt
        self.camera_idle_s += dt
        self.camera_idle_stages += 1
        return not self._camera_jobs[-1].done

    def finish_camera_work(self) -> None:
        """Render and search every captured frame now (they are still published at their ticks)."""
        for job in self._camera_jobs:
            if not job.done:
                t0 = perf_counter()
                while not job.done:
                    self._run_stage(job)
                self.camera_s += perf_counter() - t0

    def _run_stage(self, job: _CameraJob) -> None:
        if job.stages is None:
            job.stages = self._camera_frame_stages(job.capture)
        try:
            next(job.stages)
        except StopIteration as finished:
            job.frame = finished.value
            job.done = True
            job.stages = None

    def _publish_frame(self) -> FrameOut | None:
        """The oldest captured frame, finished now if its stages are not all done (in order:
        older frames first); None when the camera gave no frame (stopped)."""
        jobs = self._camera_jobs
        job = jobs[0]
        if not job.done:
            t0 = perf_counter()
            stages = job.stages if job.stages is not None else self._camera_frame_stages(job.capture)
            job.frame = run_stages(stages)       # the rest of its stages in one loop
            job.done = True
            job.stages = None
            self.camera_s += perf_counter() - t0
        jobs.popleft()
        return job.frame

    def _camera_frame_stages(self, cap: CameraCapture):
        """The frame of ``cap``, rendered and searched, as a generator of stages (returns the
        FrameOut, or None when the camera is stopped)."""
        cam, tracker = self.camera, self._tracker
        t, q = cap.time_usec, cap.quaternion
        pose = (cap.position, q, cap.target_position, cap.target_heading)
        # The extractor takes its moments on the floor plane given the floor's normal in the
        # body frame (removes the perspective bias of tilted views). A real camera node gets it
        # from its attitude estimate; here the true attitude stands in (a 2 degree error would
        # move the ~1 px correction by ~0.1 px).
        down = down_in_body(q)
        features = None
        window = None if self.full_frames else tracker.window
        if window is None and not self.full_frames and cam.shows_no_target(*pose, tracker.cfg.min_greenness):
            # No arrow pixel in the frame and no green the floor, wall and noise could make: the
            # full search would find nothing, so the frame is not drawn; the same noise draw as
            # its render (docs/sitl.md). Saves a whole frame's render and search while the target
            # is out of view (on the ground before take-off, after it has left the view). Asked
            # only without a tracking window: with one, the target was seen a frame ago, the
            # answer is nearly always no, and the test (~6 us) would tax every tracked frame.
            cam.skip_frame(*pose)
            self.frames_skipped += 1
            index = self.frame_index
            self.frame_index += 1
            return FrameOut(t, index, None, None, None, cap.position, q)
        if window is not None:
            # only the extractor's tracking window is rendered (the features are those of the
            # whole frame: the window search reads nothing else); a miss renders everything
            image = yield from cam.render_stages(*pose, roi=window, green_threshold=tracker.cfg.min_greenness)
            if image is None:
                return None  # camera stopped: no frame at all
            # the window's greenness and mask, when the compiled pass measured them as it drew
            features = yield from tracker.search_window_stages(image, intr=self.intrinsics, down_body=down,
                                                               green=cam.window_green)
        if features is None:
            image = yield from cam.render_stages(*pose)
            if image is None:
                return None
            features = yield from tracker.full_search_stages(image, intr=self.intrinsics, down_body=down)
        if features is not None and self.camera_bias_on and self.camera_bias_px != 0.0:
            b = self.camera_bias_px
            features = dataclasses.replace(features, u=features.u + b, v=features.v + b,
                                           bbox_left=features.bbox_left + b, bbox_top=features.bbox_top + b)
        lt = landing_target_fields(features, self.intrinsics, self.target_length) if features is not None else None
        index = self.frame_index
        self.frame_index += 1
        return FrameOut(t, index, image, features, lt, cap.position, q)

    def _truth(self, t: int) -> TruthOut:
        dyn = self.dynamics
        tgt = self.target
        tv = tgt.velocity
        return TruthOut(t, dyn.position, dyn.velocity, dyn.quaternion, dyn.rates, dyn.acceleration_ned,
                        dyn.specific_force, dyn.euler(), (tgt.north, tgt.east, 0.0), (tv[0], tv[1], 0.0), tgt.heading,
                        self._wind_now, dyn.landed)
