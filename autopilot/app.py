"""quad-autopilot: the onboard program, composed PX4-style.

    sim link -> inputs (validation, lockstep verdicts) -> estimator (EKF) -> commander
      (modes, arming, failsafes) -> navigator (per-mode setpoints) -> cascade (PID loops,
      mixer) -> HIL_ACTUATOR_CONTROLS echo
    ground-station links <-> services (telemetry, commands, parameters, MAVFTP NAK)

One thread, one ``select`` over every link.  Each HIL_SENSOR (in order, validated) drives
one predict, the aiding updates of the messages that arrived before it, the commander, the
navigator and the cascade, and is answered by exactly one HIL_ACTUATOR_CONTROLS echoing its
``time_usec``; in flight the cascade's inner loops answer it and its outer loops, the
commander and the navigator run after the send, for the next sample (PX4's order:
docs/control.md "The loops' order").  Telemetry, heartbeats and the wall-clock checks run
between samples.
"""
from __future__ import annotations

import argparse
import math
import os
import select
import signal
import sys
import time

from autopilot.commander import (Commander, CommanderConfig, FlightInputs, Mode, PrearmInputs, PrearmReport,
                                 Severity, mode_from_px4, prearm_failures)
from autopilot.control import Cascade, Mixer, frame_rotors
from autopilot.control import kernels as control_kernels
from autopilot.estimation import Ekf, ekf_kernels
from autopilot.hardware import MAV_COMP_ID_CAMERA
from autopilot.inputs import InputGate, InputLimits, Verdict
from autopilot.navigator import Navigator, NavigatorConfig
from autopilot.params import ParamError, ParamFileError, ParamTable, to_float32
from autopilot.services import commands as cmds
from autopilot.services.ftp import nak_payload
from autopilot.services.offboard import OffboardLink
from autopilot.services.param_service import ParamService
from autopilot.services.sim_link import SIM_DEFERRED, SimLink
from mavio.fastparse import ImuFrame, Pending, TargetFrame
from autopilot.services.telemetry import (FAST, MSG, STREAM_PARAMS, StreamScheduler, Telemetry, TelemetryClock,
                                          statustext_chunks)
from autopilot.timing import LatencyHistogram
from autopilot.vision.pinhole import CameraIntrinsics
from mavio.gcbooks import GcBooks
from mavio.link import LinkError, mavlink, open_link
from mavio.signing import KeyFileError, enable_signing, load_key, rejections
from mavio.spin import SpinWait, parse_spin_us

__all__ = ["Autopilot", "main", "DEFAULT_SIM", "DEFAULT_GCS"]

DEFAULT_SIM = "udpout:127.0.0.1:4560"
DEFAULT_GCS = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540", "udpin:127.0.0.1:14580")
SYSTEM_ID, COMPONENT_ID = 1, 1
TARGET_SYSTEM_ID = 201
FORCE_MAGIC = 21196
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_CMD_GET_HOME_POSITION = 410
NAMED_VALUE_INT_ID = 252            # REQUEST_MESSAGE of it: the rejected-input counters
MIN_INTERVAL_US, MAX_INTERVAL_US = 1000.0, 1e8   # SET_MESSAGE_INTERVAL: at most 1 kHz, at least every 100 s
SIM_LINK_ID = 1                     # MAVLink 2 signing link ids of our links (the GCS links follow)
# lockstep: the cap of the adaptive spin for the next sample after a command went out (mavio.spin;
# docs/autopilot.md has the measurement behind the default); the environment variable overrides it
# (benchmarks, quad-gcs run's children)
DEFAULT_SPIN_US = 500.0   # measured: docs/performance.md ("both programs spinning")
# lockstep: the telemetry built in the waits is held and sent in one datagram once its oldest frame
# has waited TX_HOLD_WALL_S of wall time, or TX_HOLD_SAMPLES samples (256 ms of flight time), and
# always before anything else goes out; its values are those of its own sample. At 20x ~50 samples'
# frames a datagram instead of ~4: the ground station's reader (which drains on the same wall period,
# groundstation.client.DRAIN_PERIOD_S) and this sendto see ~100 datagrams a wall second, not ~600
# (docs/performance.md, sixth wave WAKE9)
TX_HOLD_SAMPLES = 64
TX_HOLD_WALL_S = 0.01
TX_HOLD_ENV = "QUADTRACK_AP_TX_HOLD_MS"   # overrides TX_HOLD_WALL_S (an A/B; 0: the earlier rule, 4 samples)
SPIN_ENV = "QUADTRACK_AP_SPIN_US"


def _tx_hold_s() -> float:
    """TX_HOLD_WALL_S, or $QUADTRACK_AP_TX_HOLD_MS (0..100 ms) where it is set and valid."""
    text = os.environ.get(TX_HOLD_ENV)
    if text is None:
        return TX_HOLD_WALL_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 <= value <= 100.0:
        print(f"quad-autopilot: ${TX_HOLD_ENV}={text!r} is not 0..100 ms; using {TX_HOLD_WALL_S * 1e3:g}",
              file=sys.stderr)
        return TX_HOLD_WALL_S
    return value / 1000.0

_S = mavlink
_SENSOR_IMU = _S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
_SENSOR_MAG = _S.MAV_SYS_STATUS_SENSOR_3D_MAG
_SENSOR_FLOW = _S.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
_SENSOR_RANGE = _S.MAV_SYS_STATUS_SENSOR_LASER_POSITION
_SENSOR_VISION = _S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
_SENSOR_AHRS = _S.MAV_SYS_STATUS_AHRS
_SENSOR_CONTROL = (_S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
_SENSOR_BATTERY = _S.MAV_SYS_STATUS_SENSOR_BATTERY
_INF = math.inf
# sitl profile: a silent sensor link is judged when the samples resume (a paused simulator, its
# world paused with it, loses no sensor time), or after this many FS_IMU_TMO of silence
IMU_SILENCE_TERMINATE = 4.0
_HIL_SENSOR = mavlink.MAVLink_hil_sensor_message
# the aiding frames a lockstep sample reads after its send when they precede its HIL_SENSOR
# (range, flow, battery: their fusion is after the send already; not the camera's, fused before)
# (Pending: one of those, checked, not unpacked; TargetFrame: the camera's, checked and unpacked)
_READ_AFTER_SEND = frozenset(SIM_DEFERRED) | {Pending, TargetFrame}
_SAMPLE_TYPES = (_HIL_SENSOR, ImuFrame)     # ImuFrame: a checked HIL_SENSOR's sample values (mavio.fastparse)
# compared by identity on the sample path (a verdict and a mode are always members): an IntEnum
# class attribute and its == cost ~0.15 us a test
_RESET, _GAP, _STANDBY = Verdict.RESET, Verdict.GAP, Mode.STANDBY


class _Named:
    """Stands for a message in ``_internal_error`` where there is none (telemetry)."""

    def __init__(self, name: str):
        self._name = name

    def get_type(self) -> str:
        return self._name


class Autopilot:
    """The whole onboard program; ``run()`` until ``stop()`` (or a signal)."""

    def __init__(self, params: ParamTable, *, sim_url: str = DEFAULT_SIM, gcs_urls=DEFAULT_GCS,
                 profile: str = "sitl", params_path: str | None = None,
                 origin: tuple[float, float, float] | None = None, log=sys.stderr, spin_us: float = 0.0):
        self.params = params
        self.params_path = params_path
        self.profile = profile
        self.log = log
        self._origin_override = origin
        p = params
        # links first: a taken port is an error before anything else happens
        self.gcs_links = []
        if profile == "hardware":
            # a flight-control board: SET_ATTITUDE_TARGET out, its mode and arming managed (docs/hardware.md)
            self.sim = OffboardLink(sim_url, system=SYSTEM_ID, loss_timeout=p["FS_IMU_TMO"])
        else:
            self.sim = SimLink(sim_url, system=SYSTEM_ID, component=COMPONENT_ID, lockstep=(profile == "sitl"),
                               loss_timeout=p["FS_IMU_TMO"])
        try:
            for url in gcs_urls:
                self.gcs_links.append(open_link(url, system=SYSTEM_ID, component=COMPONENT_ID))
        except LinkError:
            self.close()
            raise
        self.mav = self.gcs_links[0].mav if self.gcs_links else self.sim.link.mav

        # flight stack
        self.gate = InputGate(profile, InputLimits.from_params(p))
        if profile == "sitl":
            # beside the simulator (a desktop): the EKF's compiled kernels; not on a companion
            # computer, where numba's ~140 MB of LLVM is not worth their ~17 us (docs/performance.md)
            ekf_kernels.enable()
        self.ekf = Ekf(p.ekf_params(), camera=self._camera(), target_length_m=p["TGT_LENGTH"])
        self.commander = Commander(CommanderConfig.from_params(p))
        self.navigator = Navigator(NavigatorConfig.from_params(p))
        if profile == "sitl":
            from autopilot.estimation import frenet_kernel

            if frenet_kernel.enable():
                # the TRACK sample's Frenet reference in one compiled call (the same reference)
                self.navigator.use_kernel()
        self.cascade = Cascade(p.control_params(), self._mixer(), gravity=p["EKF_GRAV"])
        if profile == "sitl" and control_kernels.enable():
            # the cascade's numerics in one compiled call a sample (~20 us less on the lockstep
            # critical path); a companion computer (hardware) keeps the loop objects, without numba
            self.cascade.use_kernel()
        self._frame_pending = False
        # lockstep (the sitl profile): what the command does not need runs after it is sent;
        # a board (hardware) reads the estimate while sending its setpoint, so it keeps one order
        self._split_sample = profile == "sitl"
        # lockstep: a camera measurement fused after the send too (at its capture time, so the
        # filter is the same; the command sees it one sample later); False: before the command
        self._camera_after_send = False
        # lockstep: the range, flow and battery frames before this datagram's HIL_SENSOR, read
        # after its send, with the input gate's clock as it was before the sample
        self._early: list = []
        self._early_clock: tuple[int | None, int] = (None, 0)
        # lockstep: after answering a sample, poll the links briefly before blocking (mavio.spin:
        # bounded, yields, learns the simulator's turn, backs off when it does not pay)
        self.spin_s = spin_us * 1e-6 if profile == "sitl" else 0.0
        self.spinner: SpinWait | None = None
        self._answered = False

        # state seen by telemetry (the VehicleView of services.telemetry)
        self._estimate = None
        self._estimate_due = False      # lockstep: the NavEstimate of the last sample is built when read
        self.time_usec = 0
        self.time_boot_ms = 0
        self.battery_v = math.nan
        self.battery_pct = math.nan
        self.sensors_ok = 0
        self.prearm_ok = False
        self._prearm_report = PrearmReport()     # why arming would be refused, said unasked
        self._imu_silent_since: float | None = None   # sitl profile: IMU-loss verdict pending (wall)
        self.origin = self._origin()

        # sensor bookkeeping on the flight clock (seconds)
        self._t_range = -_INF
        self._t_flow = -_INF
        self._t_target = -_INF
        self._range_m: float | None = None
        self._target_size_px: float | None = None
        self._pending_flow = []
        self._pending_range: float | None = None
        self._after_ack = None
        self._pending_target = []
        self._last_motors: tuple[float, ...] = (0.0,) * 4
        self._imu_dt_avg = 0.0
        self._last_gyro_norm = _INF
        self._last_accel_norm = 0.0
        self._last_thrust: float | None = None

        # ground stations (wall clock)
        self._gcs_heard_wall: float | None = None
        self._statustext_id = 0
        self._announce_queue: list[tuple[int, str]] = []
        self.telemetry = Telemetry(self.mav, self)
        self.tclock = TelemetryClock()
        rates = {MSG["HEARTBEAT"]: 1.0}
        rates.update({msgid: p[name] for msgid, name in STREAM_PARAMS.items()})
        self.scheduler = StreamScheduler(rates)
        # the high-rate streams packed for each link from their values (its own sequence, signing)
        self._tx_links = [(link, Telemetry.packers(link.mav)) for link in self.gcs_links]
        # lockstep: the telemetry due after a sample is sent from the next wait for the simulator
        # (SpinWait's work: built from the state the sample left, nothing changes until the next
        # sample is read; then sent), off the critical path. What the wait leaves (the sample came
        # first, the work was skipped) is built before that sample is read (_tx_due -> _tx_built)
        # and sent by a later wait's work with what is due then, in order; at the latest once it
        # has waited TX_HOLD_SAMPLES samples, and before anything else goes out (_tx_flush)
        self._tx_in_wait = profile == "sitl" and self.spin_s > 0.0
        self._tx_due: list[int] = []
        self._tx_built: list[tuple[int, object]] = []
        self._tx_held = 0               # samples the oldest of _tx_built has waited
        self._tx_since = 0.0            # wall time (monotonic) the oldest of _tx_built was built
        self._tx_hold_s = _tx_hold_s()
        self._tx_hold_samples = TX_HOLD_SAMPLES if self._tx_hold_s > 0.0 else 4
        self.param_service = ParamService(p, self.mav, self.announce)
        self.handlers = self._command_handlers()
        if profile == "hardware":
            self.sim.attach(self)
        self.counters = {"commands": 0, "acks": 0, "samples": 0, "ftp_nak": 0}
        p.on_change(self._param_changed)
        self._errors_seen: set = set()
        self._stop = False
        # receive-to-send time of every new sample (printed on exit; docs/performance.md)
        self.compute_times = LatencyHistogram()
        self.compute_cpu = LatencyHistogram()    # the same span in this thread's CPU time (no preemption)
        self.after_send_cpu = LatencyHistogram()  # the sample's work done after the send (CPU time)
        self._t_rx_cpu_ns = 0
        self.cpu_start: float | None = None     # CPU seconds used before the first sample
        self.gc_books = GcBooks()                # the cyclic collector's pauses from the first sample on
        self._t_rx_ns = 0

    # ------------------------------------------------------------------ VehicleView for telemetry
    @property
    def estimate(self):
        """The estimator's NavEstimate after the last sample (None before the first).

        Lockstep builds it only when something reads it (telemetry at its stream rates, the
        pre-arm check, commands): the filter does not change between samples, so it is the
        estimate the sample left, and most samples need none (the command reads the filter's
        FlightEstimate)."""
        if self._estimate_due:
            self._estimate_due = False
            self._estimate = self.ekf.output()
        return self._estimate

    @estimate.setter
    def estimate(self, value) -> None:
        self._estimate = value
        self._estimate_due = False

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def custom_mode(self) -> int:
        return self.commander.custom_mode

    @property
    def landed_state(self) -> int:
        return int(self.commander.landed_state)

    # ------------------------------------------------------------------ configuration
    def _camera(self) -> CameraIntrinsics:
        p = self.params
        return CameraIntrinsics(int(p["CAM_WIDTH"]), int(p["CAM_HEIGHT"]), p["CAM_HFOV"])

    def _mixer(self) -> Mixer:
        p = self.params
        frame = "x" if p["CA_FRAME"] >= 0.5 else "plus"
        return Mixer.from_geometry(frame_rotors(frame, p["CA_ARM_LEN"]), p["CA_YAW_RATIO"])

    def _origin(self) -> tuple[float, float, float]:
        if self._origin_override is not None:
            return self._origin_override
        out = []
        for name in ("ORIGIN_LAT", "ORIGIN_LON", "ORIGIN_ALT"):
            d = self.params.definition(name)
            v = self.params[name]
            # the REAL32 value of the default stands for the exact default
            out.append(d.default if v == to_float32(d.default) else v)
        return tuple(out)

    def _param_changed(self, name: str, value: float) -> None:
        p = self.params
        d = p.definition(name)
        if d.group == "ekf":
            self.ekf.params = p.ekf_params()
        elif d.group == "control":
            self.cascade.set_params(p.control_params())
        if name.startswith("CAM_") or name == "TGT_LENGTH":
            self.ekf.camera = self._camera()
            self.ekf.target_length_m = p["TGT_LENGTH"]
            self.cascade.set_params(p.control_params())
        if name.startswith("CA_"):
            if self.commander.armed:
                self._frame_pending = True
                self.announce(Severity.NOTICE, f"{name} applies at the next disarm")
            else:
                self.cascade.mixer = self._mixer()
        if name.startswith("ORIGIN_"):
            self._origin_override = None
            self.origin = self._origin()
        if name in ("FS_IMU_TMO",):
            self.sim.loss_timeout = value
        if name.startswith("IN_"):
            self.gate.limits = InputLimits.from_params(p)
        for msgid, pname in STREAM_PARAMS.items():
            if pname == name:
                self.scheduler.set_default(msgid, value)
        self.commander.configure(CommanderConfig.from_params(p))
        self.navigator.configure(NavigatorConfig.from_params(p))

    # ------------------------------------------------------------------ announcements
    def announce(self, severity: int, text: str) -> None:
        self._announce_queue.append((int(severity), text))

    def _flush_announcements(self) -> None:
        msgs = self.commander.drain_messages()
        if self._announce_queue:
            msgs = self._announce_queue + msgs
            self._announce_queue = []
        for severity, text in msgs:
            if self.log is not None:
                print(f"[{self.time_boot_ms / 1000.0:9.3f}] {text}", file=self.log, flush=True)
            self._statustext_id = (self._statustext_id % 65535) + 1
            for m in statustext_chunks(self.mav, severity, text, self._statustext_id):
                self._broadcast(m)

    def _broadcast(self, msg) -> None:
        if self._tx_built or self._tx_due:
            self._tx_flush()     # the telemetry due before it goes out first: the order stays
        for link in self.gcs_links:
            link.send(msg)

    # ------------------------------------------------------------------ telemetry out
    def _tx_build(self, msgid: int):
        """The stream's values (a FAST one) or message, from the current state; None: nothing."""
        try:
            if msgid in FAST:
                return self.telemetry.values(msgid)
            return self.telemetry.build(msgid)
        except Exception as exc:   # one bad value must not end the program: count it, say it once
            self._internal_error("telemetry", _Named(f"message {msgid}"), exc)
            return None

    def _tx_send(self, items: list) -> None:
        """Built telemetry out, in order: to each link its frames in one datagram (one send, one
        wake-up of the ground station), each frame packed by that link's encoder."""
        for link, packers in self._tx_links:
            mav = link.mav
            frames = []
            for msgid, item in items:
                if item is None:
                    continue
                if type(item) is tuple:
                    frames.append(packers[msgid].pack(*item))
                else:            # pymavlink's MAVLink.send, without its write
                    buf = item.pack(mav)
                    mav.seq = (mav.seq + 1) % 256
                    mav.total_packets_sent += 1
                    mav.total_bytes_sent += len(buf)
                    frames.append(buf)
            if frames:
                link.write_frames(frames)

    def _tx_work(self) -> bool:
        """The lockstep wait's work, two steps: the due telemetry built (the state the sample
        left), then sent once the oldest has been held long enough (TX_HOLD_WALL_S,
        TX_HOLD_SAMPLES: the samples' frames in one datagram); True while a step is left."""
        if self._tx_due:
            self._tx_capture()
            return True
        if self._tx_held < self._tx_hold_samples and time.monotonic() - self._tx_since < self._tx_hold_s:
            return False         # held: the next samples' frames go in the same datagram
        built, self._tx_built = self._tx_built, []
        self._tx_held = 0
        self._tx_send(built)
        return False

    def _tx_capture(self) -> None:
        """The due telemetry built now, before the next sample changes the state it reads."""
        if self._tx_due:
            if not self._tx_built:
                self._tx_since = time.monotonic()
            self._tx_built += [(msgid, self._tx_build(msgid)) for msgid in self._tx_due]
            self._tx_due = []

    def _tx_flush(self) -> None:
        """Everything pending sent, in order (what is not built yet, from the current state)."""
        self._tx_capture()
        built, self._tx_built = self._tx_built, []
        self._tx_held = 0
        self._tx_send(built)

    # ------------------------------------------------------------------ the sensor path
    def _on_sim_messages(self, msgs: list, wall: float) -> None:
        """The simulator's messages of one receive, in order. Lockstep: when the first
        frames are only range, flow and battery, followed by a HIL_SENSOR (the simulator sends
        it last), the sample runs first and they are gated after its command went
        out (``_read_early``), before its deferred fusion: the same gate verdicts and the same
        filter operations in the same order (tests/autopilot/test_aiding_read_after_send.py).
        The sim link hands them over as checked frames (mavio.fastparse.Pending: CRC and
        signature verified in the datagram's order), unpacked when read here.
        A camera frame among them is gated now, before the sample (its line of sight is fused
        before the command), unless its measurement is fused after the send too
        (``_camera_after_send``): the gate's verdict on each frame depends on the clock alone, so
        the same verdicts. What that sample's command does not see: that datagram's range reading
        and ages and battery (the commander's and navigator's inputs, one sample, 4 ms, later),
        and its camera measurement when fused after the send."""
        start = 0
        if self._split_sample and len(msgs) > 1:
            n = len(msgs)
            while start < n and type(msgs[start]) in _READ_AFTER_SEND:
                start += 1
            if 0 < start < n and type(msgs[start]) in _SAMPLE_TYPES:
                early = msgs[:start]
                if not self._camera_after_send:
                    camera = [msg for msg in early if msg.get_type() == "LANDING_TARGET"]
                    if camera:
                        for msg in camera:
                            self._handle_sim_message(msg, wall)      # the camera's, before the sample
                        early = [msg for msg in early if msg.get_type() != "LANDING_TARGET"]
                self._early = early
                self._early_clock = self.gate.clock()
            else:
                start = 0
        for msg in msgs[start:] if start else msgs:
            self._handle_sim_message(msg, wall)
            if self._early:              # the sample failed before reading them
                self._read_early(wall)

    def _read_early(self, wall: float) -> None:
        """The aiding frames that preceded the sample's HIL_SENSOR, gated as they would have
        been before it: the gate's clock (stale checks, the range's time) as it was then."""
        early, self._early = self._early, []
        self.gate.gate_as_of(self._early_clock, early, lambda msg: self._handle_sim_message(msg, wall))

    def _handle_sim_message(self, msg, wall: float) -> None:
        """One simulator message (a checked ``Pending`` frame's fields unpacked first); a failure
        is counted and said once, never the end of the program."""
        try:
            if type(msg) is ImuFrame:
                # the lockstep's HIL_SENSOR as the sim link decodes it: its values, no message object
                if self.gate.wants("HIL_SENSOR"):
                    self._on_imu(msg.time_usec, msg.accel, msg.gyro, msg.mag, msg.fields_updated, wall)
                return
            if type(msg) is TargetFrame:
                # the camera's LANDING_TARGET as the sim link decodes it: its values, no message object
                if self.gate.wants("LANDING_TARGET"):
                    self._on_target(msg)
                return
            if type(msg) is Pending:
                msg = msg.fields()      # its values by the message's names, without the message object
            self._on_sim_message(msg, wall)
        except Exception as exc:
            self._internal_error("sensor path", msg, exc)

    def _on_sim_message(self, msg, wall: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT" or kind == "BAD_DATA":
            return
        gate = self.gate
        if not gate.wants(kind):
            return
        if kind == "HIL_SENSOR":
            self._on_imu(msg.time_usec, (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro),
                         (msg.xmag, msg.ymag, msg.zmag), msg.fields_updated, wall)
        elif kind == "HIL_OPTICAL_FLOW" or kind == "OPTICAL_FLOW_RAD":
            s = gate.flow(msg.time_usec, msg.integrated_x, msg.integrated_y, msg.integrated_xgyro,
                          msg.integrated_ygyro, msg.integration_time_us, msg.quality, msg.distance)
            if s is not None:
                self._pending_flow.append(s)
        elif kind == "DISTANCE_SENSOR":
            alive, dist = gate.range(msg.time_boot_ms, msg.current_distance, msg.min_distance,
                                     msg.max_distance, msg.orientation, getattr(msg, "signal_quality", 100))
            if alive:
                self._t_range = gate.flight_s
                self._range_m = dist
                if dist is not None:
                    self._pending_range = dist
        elif kind == "LANDING_TARGET":
            self._on_target(msg)
        elif kind == "BATTERY_STATUS":
            b = gate.battery(msg.voltages[0], msg.battery_remaining)
            if b is not None:
                self.battery_v, self.battery_pct = b
        elif kind == "HIGHRES_IMU":
            self._on_imu(msg.time_usec, (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro),
                         (msg.xmag, msg.ymag, msg.zmag), msg.fields_updated & 0x1FF, wall)
        elif kind == "SCALED_IMU":
            g = 9.80665e-3
            self._on_imu(msg.time_boot_ms * 1000, (msg.xacc * g, msg.yacc * g, msg.zacc * g),
                         (msg.xgyro * 1e-3, msg.ygyro * 1e-3, msg.zgyro * 1e-3),
                         (msg.xmag * 1e-3, msg.ymag * 1e-3, msg.zmag * 1e-3), 0x1FF, wall)

    def _on_target(self, msg) -> None:
        """A camera measurement (LANDING_TARGET, or the sim link's TargetFrame of it: the same
        fields), gated, held for the next sample's fusion."""
        s = self.gate.target(msg.time_usec, msg.angle_x, msg.angle_y, msg.distance, msg.size_x, msg.size_y,
                             msg.q, msg.position_valid, msg.frame)
        if s is not None:
            # its capture time on the IMU's clock: the simulator stamps a frame with it (lockstep
            # or free-running, one clock); a camera node's clock is its own (no TIMESYNC): None,
            # its arrival (the sample it is fused at), less PLND_LAG
            stamp = msg.time_usec if self.profile == "sitl" and msg.time_usec else None
            self._pending_target.append((stamp, s))

    def _on_imu(self, t_usec: int, acc, gyro, mag, fields_updated: int, wall: float) -> None:
        gate = self.gate
        prev_t = gate.last_t_usec
        verdict, sample = gate.imu(t_usec, acc, gyro, mag, fields_updated)
        if self._early and (sample is None or verdict == Verdict.RESET or verdict == Verdict.GAP):       # (_early is filled only when the sample splits)
            self._read_early(wall)      # not a deferred sample: what preceded it, first
        if self.sim.note_sample(wall):
            # the sitl profile's pending verdict: did sensor time pass unseen (a lost link, a new
            # simulator), or did the simulator's world pause with its samples?
            pending, self._imu_silent_since = self._imu_silent_since, None
            lost_s = _INF if prev_t is None or t_usec < prev_t else (t_usec - prev_t) * 1e-6
            if pending is not None and lost_s <= self.params["FS_IMU_TMO"]:
                self.announce(Severity.NOTICE, f"sensor link: samples resumed after {wall - pending:.1f} s with "
                                               f"{lost_s * 1e3:.0f} ms of sensor time between them (the "
                                               f"simulator paused): the flight goes on")
            else:
                if pending is not None:
                    self.announce(Severity.CRITICAL, "sensor link: " + (f"{lost_s:.2f} s of sensor time lost"
                                  if lost_s < _INF else "a new sensor clock") + " while it was silent")
                    self._imu_lost()
                self.commander.on_imu_restored()
                self.announce(Severity.NOTICE, "sensor link: samples resumed")
        if sample is None:
            # REPEAT / OLD / REJECT: the handshake still wants an answer, the filter nothing
            self.sim.send_actuators(t_usec, self._last_motors, self.commander.armed)
            return
        self.counters["samples"] += 1
        if self.cpu_start is None:
            self.cpu_start = _cpu_s()
            self.gc_books.start()       # the collector's pauses while streaming (mavio.gcbooks)
        dt = 0.004
        if verdict is _RESET or verdict is _GAP:
            self.ekf.reset()
            self.cascade.reset()
            self._pending_flow.clear()
            self._pending_range = None
            self._imu_dt_avg = 0.0
            self._t_range = self._t_flow = self._t_target = -_INF
            if verdict == Verdict.RESET and gate.restarted_unflagged:
                # no reset bit (a board rebooted): say what was seen, not what was told
                self.announce(Severity.WARNING, "sensor clock restarted: estimator re-initialised")
            else:
                self.announce(Severity.NOTICE if verdict == Verdict.RESET else Severity.WARNING,
                              "estimator re-initialised: " + ("simulator restarted" if verdict == Verdict.RESET
                                                              else "gap in the IMU samples"))
        elif prev_t is not None:
            dt = (t_usec - prev_t) * 1e-6
            self._imu_dt_avg = dt if self._imu_dt_avg == 0.0 else self._imu_dt_avg + 0.02 * (dt - self._imu_dt_avg)
        t = gate.flight_s

        ekf = self.ekf
        ekf.landed = not self.commander.in_air
        split = self._split_sample
        # lockstep: the command goes out from the propagated state; the covariance step, the
        # magnetometer's heading and the range and flow measurements that arrived since the last
        # sample are fused after the send, the filter's same operations in the same order, while
        # the simulator computes (docs/performance.md). A camera measurement's line of sight is
        # fused before the command (its 4 ms later effect costs ~4 % of the tracking RMS), with
        # the covariance step first and the rest after the send; the filter's order is
        # predict, camera (line of sight, course), magnetometer, range, flow, in both forms
        camera_first = split and self._pending_target and not self._camera_after_send
        # PX4's order (docs/control.md, "The loops' order"), in both profiles: in flight with a
        # setpoint held, only the inner loops (attitude, rate, mixer) run before the send, on this
        # sample's attitude and rates against the attitude setpoint and collective the last
        # sample's outer loops left; the commander, the navigator and the outer loops run after
        # it (their setpoint acts from the next sample, 4 ms later). The armed state and mode are
        # read here, before the send: a disarm, kill or idle (a ground station's command between
        # samples, or the commander's decision on the last sample) cuts this sample's command.
        # Disarmed, idle, with no setpoint held (the first sample of a flight, after a reset), or
        # with a camera measurement fused before the send, the whole sample runs before the send,
        # as the single-rate law: the camera's correction acting one sample later cost +3.7 % of
        # the tracking RMS, the other samples' outer loops one sample later nothing measurable
        # (docs/performance.md, RATE7's section).
        com = self.commander
        cascade = self.cascade
        inner_only = (com.armed and com.mode is not _STANDBY and cascade.has_setpoint
                      and not (self._pending_target and not (split and self._camera_after_send)))
        if not split:
            ekf.predict(t_usec, sample.gyro, sample.accel)
            if self._pending_target:
                self._fuse_camera(t)
            if sample.mag is not None:
                ekf.update_mag(sample.mag)
            self._fuse_aiding(t)
            est = ekf.output()
            self.estimate = est
        else:
            if camera_first:
                ekf.predict(t_usec, sample.gyro, sample.accel)
                self._fuse_camera(t)        # the magnetometer, range and flow: after the send
            else:
                ekf.predict_state(t_usec, sample.gyro, sample.accel)
            # the full NavEstimate (telemetry) is built after the send; the inner loops read only
            # the attitude and rates
            est = None if inner_only else ekf.flight_estimate()
            if self._pending_flow:
                self._t_flow = t            # flow received (its age for the failsafe), fused after the send

        dt_c = min(max(dt, 1e-4), 0.05)
        if inner_only:
            q, rates = (est.q, est.rates) if est is not None else ekf.attitude_rates
            motors = cascade.inner_step(dt_c, q, rates)
            armed = True
        else:
            mode, armed, sp = self._decide(t, est, wall)
            if not armed:
                motors = (0.0,) * cascade.mixer.n
                cascade.reset()
                self._last_thrust = None
            elif mode == Mode.STANDBY:
                idle = self.params["ARM_IDLE_THR"]
                motors = (idle,) * cascade.mixer.n
                cascade.reset()
                self._last_thrust = None
            else:
                size = self._target_size_px if t - self._t_target < 0.1 else None
                # both steps on this sample (outer, then inner), without the ControlInput and ControlStatus
                motors, self._last_thrust = cascade.command(dt_c, est, size, sp)
        self._last_motors = motors
        self.sim.send_actuators(t_usec, motors, armed)
        self._answered = True
        self.compute_times.add(time.perf_counter_ns() - self._t_rx_ns)
        t_sent_cpu = time.thread_time_ns()
        self.compute_cpu.add(t_sent_cpu - self._t_rx_cpu_ns)
        # what only telemetry and the pre-arm check read, after the send
        # the wire's widths (a board's stamps may be huge): time_boot_ms wraps after 49.7 days, as MAVLink's does
        self.time_usec = gate.flight_usec & 0xFFFFFFFFFFFFFFFF
        self.time_boot_ms = (gate.flight_usec // 1000) & 0xFFFFFFFF
        gx, gy, gz = sample.gyro
        ax, ay, az = sample.accel
        self._last_gyro_norm = math.sqrt(gx * gx + gy * gy + gz * gz)
        self._last_accel_norm = math.sqrt(ax * ax + ay * ay + az * az)
        if split:
            if self._early:
                self._read_early(wall)      # this datagram's range and flow (and camera): gated now, fused below
            ekf.predict_covariance()        # (paid already on a camera sample)
            if self._pending_target:
                self._fuse_camera(t)        # _camera_after_send
            if sample.mag is not None:
                ekf.update_mag(sample.mag)
            self._fuse_aiding(t)
            self._estimate_due = True          # built when read (telemetry, checks), not per sample
            if inner_only:
                est = ekf.flight_estimate()     # the sample's whole filter: what the outer loops read
        if inner_only:
            # the commander, the navigator and the outer loops: the next sample's setpoint
            mode, armed, sp = self._decide(t, est, wall)
            if armed and mode is not _STANDBY:
                size = self._target_size_px if t - self._t_target < 0.1 else None
                self._last_thrust = cascade.outer_step(dt_c, est, size, sp)
            # else: cut or idle from the next sample's send (read there, before it; the cascade resets)
        if split:
            self.after_send_cpu.add(time.thread_time_ns() - t_sent_cpu)

    def _decide(self, t: float, est, wall: float):
        """The commander on this sample, the airframe's table at a disarm, the navigator's setpoint:
        (mode, armed, ControlSetpoint)."""
        com = self.commander
        nav = self.navigator
        com.update(FlightInputs(t, t - self._t_range, t - self._t_flow, est.healthy, est.target_valid,
                                self.battery_pct, self._gcs_lost(wall), nav.takeoff_done, nav.touchdown,
                                self.gate.loss.fraction))
        if self._frame_pending and not com.armed:
            self._frame_pending = False
            self.cascade.mixer = self._mixer()
        mode, armed = com.mode, com.armed
        sp = nav.setpoint(mode, armed, est, t, takeoff_height=com.takeoff_height, range_m=self._range_m,
                          last_thrust=self._last_thrust)
        return mode, armed, sp

    def _fuse_aiding(self, t: float) -> None:
        """The range and flow measurements that arrived since the last IMU sample, in the
        filter's order (after predict, the camera and the magnetometer)."""
        ekf = self.ekf
        if self._pending_range is not None:
            ekf.update_range(self._pending_range)
            self._pending_range = None
        if self._pending_flow:
            for s in self._pending_flow:
                ekf.update_flow(s.integrated_x, s.integrated_y, s.integrated_xgyro, s.integrated_ygyro,
                                s.integration_time_s, s.quality, s.distance)
            self._pending_flow.clear()
            self._t_flow = t

    def _fuse_camera(self, t: float) -> None:
        """The camera's measurements that arrived since the last IMU sample (line of sight,
        depth, the arrow's course), at their capture time."""
        ekf = self.ekf
        if self._pending_target:
            lag_usec = int(round(self.params["PLND_LAG"] * 1e6))
            for stamp, s in self._pending_target:
                if stamp is None:
                    stamp = ekf.t_usec if lag_usec else None      # None: now, the sample's time
                t_capture = None if stamp is None else stamp - lag_usec
                if ekf.update_target(s.angle_x, s.angle_y, s.distance, s.heading_q, s.size_x, s.size_y,
                                     t_capture) and s.distance is not None:
                    # eps of eq. 14 from the depth along the optical axis: Z = |d| / |los|, eps = f L / Z
                    tx, ty = math.tan(s.angle_x), math.tan(s.angle_y)
                    depth = s.distance / math.sqrt(1.0 + tx * tx + ty * ty)
                    self._target_size_px = self.cascade.params.TRK_FOCAL_PX * self.cascade.params.TRK_TGT_LEN / depth
                    self._t_target = t
            self._pending_target.clear()

    # ------------------------------------------------------------------ checks
    def _gcs_lost(self, wall: float) -> bool:
        heard = self._gcs_heard_wall
        return heard is not None and wall - heard > self.params["FS_GCS_TMO"]

    def prearm_failures(self) -> tuple[str, ...]:
        t = self.gate.flight_s
        est = self.estimate
        rate = 1.0 / self._imu_dt_avg if self._imu_dt_avg > 0.0 else 0.0
        if self.sim.lost or self.gate.last_t_usec is None:
            rate = 0.0
        failures = prearm_failures(PrearmInputs(rate, t - self._t_range, t - self._t_flow,
                                                bool(est is not None and est.converged and est.healthy),
                                                self.battery_pct, self._last_gyro_norm, self._last_accel_norm),
                                   self.commander.cfg)
        if self.profile == "hardware":
            failures += self.sim.prearm_failures()   # the board: heard, attitude, not armed by another
        return failures

    def _update_health(self) -> None:
        t = self.gate.flight_s
        ok = _SENSOR_CONTROL
        if not self.sim.lost and self.gate.last_t_usec is not None:
            ok |= _SENSOR_IMU | _SENSOR_MAG
        if t - self._t_flow <= self.params["FS_FLOW_TMO"]:
            ok |= _SENSOR_FLOW
        if t - self._t_range <= self.params["FS_RNG_TMO"]:
            ok |= _SENSOR_RANGE
        if self.estimate is not None and self.estimate.target_valid:
            ok |= _SENSOR_VISION
        if self.estimate is not None and self.estimate.healthy:
            ok |= _SENSOR_AHRS
        if not (self.battery_pct < self.params["FS_BAT_PCT"]):
            ok |= _SENSOR_BATTERY
        self.sensors_ok = ok
        failures = () if self.commander.armed else self.prearm_failures()
        self.prearm_ok = not self.commander.armed and not failures
        text = self._prearm_report.update(failures, self.commander.armed, t)
        if text is not None:
            self.announce(Severity.WARNING, text)

    # ------------------------------------------------------------------ ground stations
    def _reply(self, link, msg, request) -> None:
        addr = getattr(request, "_link_addr", None)
        if link.endpoint.kind == "udpin" and addr is not None:
            link.send_to(msg, addr)
        else:
            link.send(msg)

    def _on_gcs_message(self, link, msg, wall: float) -> None:
        if msg.get_srcSystem() == SYSTEM_ID:
            if self.profile == "hardware" and msg.get_srcComponent() == MAV_COMP_ID_CAMERA \
                    and msg.get_type() == "LANDING_TARGET":
                self._on_sim_message(msg, wall)   # quad-camera on the companion: a sensor, not a GCS
            return
        kind = msg.get_type()
        self._gcs_heard_wall = wall
        target = getattr(msg, "target_system", 0)
        if target not in (0, SYSTEM_ID):
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            cmd = cmds.from_long(msg) if kind == "COMMAND_LONG" else cmds.from_int(msg)
            self.counters["commands"] += 1
            result, reason = cmds.dispatch(cmd, self.handlers)
            if result != cmds.RESULT_ACCEPTED:
                self.counters["cmd_refused"] = self.counters.get("cmd_refused", 0) + 1
            if result != cmds.RESULT_ACCEPTED and reason and not reason.startswith("~"):
                self.announce(Severity.WARNING if result == cmds.RESULT_DENIED else Severity.INFO, reason)
            ack = self.mav.command_ack_encode(cmd.command, result, 0, 0, cmd.source_system, cmd.source_component)
            self._reply(link, ack, msg)
            self.counters["acks"] += 1
            follow = getattr(self, "_after_ack", None)
            if follow is not None:
                self._after_ack = None
                for m in follow:
                    self._reply(link, m, msg)
        elif kind.startswith("PARAM_"):
            out, broadcast = self.param_service.handle(msg)
            for m in out:
                if broadcast:
                    self._broadcast(m)
                else:
                    self._reply(link, m, msg)
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self.counters["ftp_nak"] += 1
            nak = self.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                         nak_payload(msg.payload))
            self._reply(link, nak, msg)

    # ------------------------------------------------------------------ commands
    def _command_handlers(self) -> dict:
        C = _S
        return {
            C.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            C.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            C.MAV_CMD_NAV_LAND: lambda c: self._decision(self.commander.set_mode(Mode.LAND)),
            C.MAV_CMD_NAV_LOITER_UNLIM: lambda c: self._decision(self.commander.set_mode(Mode.HOLD)),
            C.MAV_CMD_DO_FOLLOW: self._cmd_follow,
            C.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            C.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_message_interval,
            C.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda c: self._send_after_ack(MSG["AUTOPILOT_VERSION"]),
            MAV_CMD_GET_HOME_POSITION: lambda c: self._send_after_ack(MSG["HOME_POSITION"]),
            C.MAV_CMD_PREFLIGHT_STORAGE: self._cmd_storage,
        }

    @staticmethod
    def _decision(d) -> tuple[int, str]:
        # the commander announced the refusal already ("~" = do not announce again)
        return (cmds.RESULT_ACCEPTED, "") if d.accepted else (cmds.RESULT_DENIED, "~" + d.reason)

    def _target_valid(self) -> bool:
        return self.estimate is not None and self.estimate.target_valid

    def _cmd_arm(self, c: cmds.Command):
        arm = c.p(1)
        force = c.p(2) == FORCE_MAGIC
        if arm == 1.0:
            failures = () if self.commander.armed else self.prearm_failures()
            return self._decision(self.commander.arm(failures, force=force))
        if arm == 0.0:
            return self._decision(self.commander.disarm(force=force))
        return cmds.RESULT_DENIED, f"arm/disarm: param1 must be 0 or 1, got {arm:g}"

    def _cmd_takeoff(self, c: cmds.Command):
        alt = c.p(7)
        height = None if math.isnan(alt) else alt - self.origin[2]   # AMSL -> above the start
        return self._decision(self.commander.takeoff(height))

    def _cmd_follow(self, c: cmds.Command):
        sysid = c.p(1)
        if sysid == 0.0:
            return self._decision(self.commander.set_mode(Mode.HOLD))
        if sysid == TARGET_SYSTEM_ID:
            return self._decision(self.commander.set_mode(Mode.TRACK, target_valid=self._target_valid()))
        return cmds.RESULT_DENIED, f"follow: system {sysid:g} is not the target ({TARGET_SYSTEM_ID})"

    def _cmd_set_mode(self, c: cmds.Command):
        base, main, sub = c.p(1), c.p(2), c.p(3)
        if math.isnan(base) or not int(base) & _S.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return cmds.RESULT_DENIED, "set mode: only custom modes (param1 = 1)"
        main_i = 0 if math.isnan(main) else int(main)
        sub_i = 0 if math.isnan(sub) else int(sub)
        mode = mode_from_px4(main_i, sub_i)
        if mode is None:
            return cmds.RESULT_DENIED, f"set mode: PX4 mode {main_i}.{sub_i} not supported (AUTO 4.1/2/3/6/8)"
        return self._decision(self.commander.set_mode(mode, target_valid=self._target_valid()))

    def _cmd_message_interval(self, c: cmds.Command):
        msgid, interval = c.p(1), c.p(2)
        if math.isnan(msgid) or math.isnan(interval):
            return cmds.RESULT_DENIED, "message interval: message id and interval needed"
        if msgid == MSG["HEARTBEAT"]:
            return cmds.RESULT_DENIED, "message interval: HEARTBEAT stays at 1 Hz (links are judged by it)"
        if not (interval in (-1.0, 0.0) or MIN_INTERVAL_US <= interval <= MAX_INTERVAL_US):
            return cmds.RESULT_DENIED, (f"message interval: {interval:g} us outside -1 (off), 0 (default) or "
                                        f"{MIN_INTERVAL_US:g}..{MAX_INTERVAL_US:g} us")
        if not self.scheduler.set_interval_us(int(msgid), interval):
            return cmds.RESULT_DENIED, f"message interval: {int(msgid)} is not a stream"
        return cmds.RESULT_ACCEPTED, ""

    def _send_after_ack(self, msgid: int):
        msg = self.telemetry.build(msgid)
        if msg is None:
            return cmds.RESULT_DENIED, f"message {msgid} not available"
        self._after_ack = [msg]
        return cmds.RESULT_ACCEPTED, ""

    def _cmd_request_message(self, c: cmds.Command):
        msgid = c.p(1)
        if msgid == NAMED_VALUE_INT_ID:
            # the rejected-input counters, one NAMED_VALUE_INT each (docs/reliability.md)
            self._after_ack = [self.mav.named_value_int_encode(self.time_boot_ms & 0xFFFFFFFF, name.encode(),
                                                                min(value, 2**31 - 1))
                               for name, value in self.rejected_input().items()]
            return cmds.RESULT_ACCEPTED, ""
        if math.isnan(msgid) or not self.telemetry.supports(int(msgid)):
            return cmds.RESULT_DENIED, f"request message: {msgid:g} not supported"
        return self._send_after_ack(int(msgid))

    def _cmd_storage(self, c: cmds.Command):
        action = c.p(1)
        if action == 1.0:
            if not self.params_path:
                return cmds.RESULT_FAILED, "save parameters: no --params FILE to save to"
            try:
                self.params.save_file(self.params_path)
            except OSError as exc:
                return cmds.RESULT_FAILED, f"save parameters: {exc}"
            self.announce(Severity.INFO, f"parameters saved to {os.path.basename(self.params_path)}")
            return cmds.RESULT_ACCEPTED, ""
        if action == 0.0:
            if not self.params_path:
                return cmds.RESULT_FAILED, "load parameters: no --params FILE"
            if self.commander.armed:
                return cmds.RESULT_DENIED, "load parameters: armed"
            try:
                self.params.load_file(self.params_path)
            except ParamFileError as exc:
                return cmds.RESULT_FAILED, str(exc)
            return cmds.RESULT_ACCEPTED, ""
        if action == 2.0:
            if self.commander.armed:
                return cmds.RESULT_DENIED, "reset parameters: armed"
            self.params.reset_defaults()
            return cmds.RESULT_ACCEPTED, ""
        return cmds.RESULT_UNSUPPORTED, f"storage: action {action:g} not supported"

    # ------------------------------------------------------------------ loop
    def _imu_lost(self) -> None:
        self.commander.on_imu_lost()
        self._last_motors = (0.0,) * self.cascade.mixer.n

    def _periodic(self, wall: float) -> None:
        if self.sim.check_loss(wall):
            self.announce(Severity.CRITICAL, "sensor link: no IMU samples (simulator or board lost)")
            if self.profile == "hardware" or not self.commander.in_air:
                self._imu_lost()
            else:
                # a simulator's world stops with its samples (lockstep, or a stalled process): the
                # verdict waits for the next sample's time, or IMU_SILENCE_TERMINATE x FS_IMU_TMO
                self._imu_silent_since = self.sim.last_sample_wall
        elif self._imu_silent_since is not None \
                and wall - self._imu_silent_since > IMU_SILENCE_TERMINATE * self.params["FS_IMU_TMO"]:
            self._imu_silent_since = None
            self._imu_lost()
        self.sim.heartbeat_due(wall, self.commander.custom_mode, self.commander.armed)
        now = self.tclock.tick(self.gate.flight_s, wall)
        due = self.scheduler.due(now)
        if due:
            if MSG["SYS_STATUS"] in due:
                self._update_health()
            if self.gcs_links:
                self._tx_due += due
                if not self._tx_in_wait:
                    self._tx_flush()
        self._flush_announcements()

    def step(self, timeout: float = 0.02) -> None:
        """One iteration: wait for data (at most ``timeout``), handle it, run the periodic work."""
        fds = [self.sim.link.fileno()]
        if self.gcs_links:
            fds += [l.fileno() for l in self.gcs_links]
        # a lost serial link's -1 left out (the usual case: all live, the same list)
        live = fds if min(fds) >= 0 else [f for f in fds if f >= 0]
        try:
            if self._answered and self.spin_s > 0.0 and timeout > 0.0:
                # a command just went out: the next sample follows the simulator's turn
                spinner = self.spinner
                if spinner is None or spinner.fds != live:
                    spinner = self.spinner = SpinWait(live, max_spin_s=self.spin_s)
                tx = self._tx_work if self._tx_due or self._tx_built else None
                readable = spinner.ready if spinner.wait(timeout, tx) else []
                if self._tx_due:
                    self._tx_capture()
            else:
                if self._tx_due or self._tx_built:
                    self._tx_flush()
                readable, _, _ = select.select(live, [], [], timeout)
        except InterruptedError:
            readable = []
        self._answered = False
        self._t_rx_ns = time.perf_counter_ns()
        self._t_rx_cpu_ns = time.thread_time_ns()
        wall = time.monotonic()
        if readable and fds[0] in readable:
            # lockstep: one datagram (the sample's) a step, answered without asking the socket
            # for more first (a poll less before the send); one queued behind it (a resend) is
            # read by the next step, at once (its fd is still readable)
            self._on_sim_messages(self.sim.recv(drain=False) if self._split_sample else self.sim.recv(), wall)
        if self._tx_built:
            # what the waits hold: sent by a later wait's work (TX_HOLD_WALL_S), unless it has waited
            # too long (the waits' work skipped: a loaded machine) or a ground station's message is
            # to be handled (its reply goes after it)
            self._tx_held += 1
            if self._tx_held > self._tx_hold_samples or 0.0 < self._tx_hold_s <= 0.5 * (wall - self._tx_since) \
                    or (readable and (len(readable) > 1 or fds[0] not in readable)):
                self._tx_flush()
        if readable:
            for link, fd in zip(self.gcs_links, fds[1:]):
                if fd in readable:
                    for msg in link.recv():
                        try:
                            self._on_gcs_message(link, msg, wall)
                        except Exception as exc:
                            self._internal_error("ground-station message", msg, exc)
        self._periodic(wall)

    def rejected_input(self) -> dict[str, int]:
        """What was refused, by kind (NAMED_VALUE_INT names, at most 10 characters):
        link-level frames (bad bytes, foreign senders, signing), sensor samples, commands,
        parameter requests, and messages whose handling failed."""
        links = [self.sim.link] + self.gcs_links
        out = {"rx_bad": sum(l.stats.get("rx_bad", 0) for l in links),
               "rx_foreign": sum(l.stats.get("rx_foreign", 0) for l in links)}
        for name, short in (("unsigned", "unsigned"), ("bad_signature", "bad_sig"), ("replayed", "replayed")):
            out[short] = sum(rejections(l)[name] for l in links)
        g = self.gate.counters
        out.update(in_nan=g["nan"], in_absurd=g["absurd"], in_stale=g["stale"], in_order=g["out_of_order"],
                   cmd_refuse=self.counters.get("cmd_refused", 0), prm_refuse=self.param_service.refused,
                   errors=self.counters.get("errors", 0))
        return out

    def _internal_error(self, where: str, msg, exc: Exception) -> None:
        """A bug or a hostile message must not stop the autopilot: count it, say it once per kind."""
        key = (where, type(exc).__name__, msg.get_type())
        self.counters["errors"] = self.counters.get("errors", 0) + 1
        if key not in self._errors_seen:
            self._errors_seen.add(key)
            import traceback
            traceback.print_exc(file=sys.stderr)
            self.announce(Severity.ERROR, f"internal error in {where} ({msg.get_type()}): {type(exc).__name__}: {exc}")

    def run(self) -> None:
        self.announce(Severity.INFO, f"quad-autopilot up: sim {self.sim.link.url}, "
                                     f"{len(self.gcs_links)} ground-station link(s), profile {self.profile}")
        while not self._stop:
            self.step()

    def stop(self, *_args) -> None:
        self._stop = True

    def close(self) -> None:
        if getattr(self, "_tx_due", None) or getattr(self, "_tx_built", None):
            try:
                self._tx_flush()
            except Exception:    # closing: a link already gone loses its frames, as a radio would
                pass
        self.sim.close()
        for link in self.gcs_links:
            link.close()


# ---------------------------------------------------------------------- command line
def _cpu_s() -> float:
    """User + system CPU seconds of this process (the benchmark's load-independent figure)."""
    t = os.times()
    return t.user + t.system


def _parse_origin(text: str) -> tuple[float, float, float]:
    try:
        parts = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--origin {text!r}: expected LAT,LON[,ALT] in degrees and metres") from None
    if len(parts) == 2:
        parts.append(0.0)
    if len(parts) != 3 or not all(math.isfinite(v) for v in parts) or not -90 <= parts[0] <= 90 \
            or not -180 <= parts[1] <= 180:
        raise argparse.ArgumentTypeError(f"--origin {text!r}: expected LAT,LON[,ALT] with |LAT| <= 90, |LON| <= 180")
    return parts[0], parts[1], parts[2]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="quad-autopilot",
                                 description="quadtrack onboard software: EKF, Frenet references, PID cascade, "
                                             "modes, failsafes and MAVLink services (not PX4; speaks its modes).")
    ap.add_argument("--sim", metavar="URL", default=DEFAULT_SIM,
                    help=f"sensor link to the simulator or board (default {DEFAULT_SIM})")
    ap.add_argument("--gcs", metavar="URL", action="append", default=None,
                    help="ground-station link; repeat for several (replaces the default list "
                         + ", ".join(DEFAULT_GCS) + ")")
    ap.add_argument("--params", metavar="FILE", default=None,
                    help="parameter file (NAME VALUE per line, # comments) loaded at start and saved on "
                         "PREFLIGHT_STORAGE; created on the first save if it does not exist")
    ap.add_argument("--profile", choices=("sitl", "hardware"), default="sitl",
                    help="input profile: sitl (HIL_* messages, lockstep) or hardware (also HIGHRES_IMU / "
                         "SCALED_IMU / OPTICAL_FLOW_RAD)")
    ap.add_argument("--signing-key", metavar="FILE", default=None,
                    help="sign every link with this MAVLink 2 key and refuse unsigned, wrongly signed and "
                         "replayed frames (key file format: docs/reliability.md; quad-gcs signing setup)")
    ap.add_argument("--spin-us", type=parse_spin_us, default=os.environ.get(SPIN_ENV, str(DEFAULT_SPIN_US)),
                    metavar="US",
                    help="lockstep (sitl profile): after each command, poll the links for the next sample at "
                         "most this long before blocking; the budget adapts to the simulator's turn and backs "
                         "off when spinning does not pay (mavio.spin; default "
                         f"{DEFAULT_SPIN_US:g}, or ${SPIN_ENV}; 0 = always block)")
    ap.add_argument("--origin", metavar="LAT,LON[,ALT]", type=_parse_origin, default=None,
                    help="NED origin for GLOBAL_POSITION_INT / HOME_POSITION (default the ORIGIN_* parameters: "
                         "47.397742,8.545594,0)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    params = ParamTable(profile=args.profile)     # the profile's defaults (autopilot.params.PROFILE_DEFAULTS)
    if args.params and os.path.exists(args.params):
        try:
            params.load_file(args.params)
        except ParamFileError as exc:
            print(f"quad-autopilot: {exc}", file=sys.stderr)
            return 2
    if args.origin is not None:
        for name, v in zip(("ORIGIN_LAT", "ORIGIN_LON", "ORIGIN_ALT"), args.origin):
            try:
                params.set(name, v)
            except ParamError as exc:
                print(f"quad-autopilot: --origin: {exc}", file=sys.stderr)
                return 2
    key = None
    if args.signing_key:
        try:
            key = load_key(args.signing_key, warn=lambda t: print(f"quad-autopilot: warning: {t}", file=sys.stderr))
        except KeyFileError as exc:
            print(f"quad-autopilot: {exc}", file=sys.stderr)
            return 2
    try:
        ap = Autopilot(params, sim_url=args.sim, gcs_urls=tuple(args.gcs) if args.gcs else DEFAULT_GCS,
                       profile=args.profile, params_path=args.params, origin=args.origin, spin_us=args.spin_us)
    except LinkError as exc:
        print(f"quad-autopilot: {exc}", file=sys.stderr)
        return 2
    if key is not None:
        enable_signing(ap.sim.link, key, SIM_LINK_ID)
        for i, link in enumerate(ap.gcs_links):
            enable_signing(link, key, SIM_LINK_ID + 1 + i)
    signal.signal(signal.SIGINT, ap.stop)
    signal.signal(signal.SIGTERM, ap.stop)
    try:
        ap.run()
    finally:
        ap.close()
        print("quad-autopilot: rejected input: " + ", ".join(f"{k} {v}" for k, v in ap.rejected_input().items()),
              file=sys.stderr, flush=True)
        c, ekf = ap.ekf.counters, ap.ekf
        n = c["target_delayed"]
        print(f"quad-autopilot: camera: {c['target_accepted']} measurements fused, {n} at an earlier capture time "
              f"(delay mean {ekf.target_delay_sum_s / max(n, 1) * 1e3:.1f} ms, max {ekf.target_delay_max_s * 1e3:.1f} ms); "
              f"refused: {c['target_late']} older than EKF_TGT_DLY_MAX, {c['target_future']} stamped in the future",
              file=sys.stderr)
        from mavio.procstat import peak_rss_mb

        rss_mb = peak_rss_mb()     # this program's own (ru_maxrss keeps a parent's across exec)
        print(f"quad-autopilot: per-sample compute in CPU time: {ap.compute_cpu.summary()}", file=sys.stderr)
        if ap.spinner is not None:
            print("quad-autopilot: lockstep spin: " + ", ".join(f"{k} {v}" for k, v in ap.spinner.stats.items())
                  + f"; budget {ap.spinner.budget_s * 1e6:.0f} us", file=sys.stderr)
        if ap.after_send_cpu.count:
            print(f"quad-autopilot: per-sample work after the send in CPU time: {ap.after_send_cpu.summary()}",
                  file=sys.stderr)
        if ap.cpu_start is not None:
            print(f"quad-autopilot: garbage collector since the first sample: {ap.gc_books.summary()}",
                  file=sys.stderr)
        print(f"quad-autopilot: per-sample compute (receive to send): {ap.compute_times.summary()}; "
              f"peak RSS {rss_mb:.0f} MB; CPU {_cpu_s() - (ap.cpu_start or _cpu_s()):.2f} s since the first sample "
              f"(user {os.times().user:.2f} s, system {os.times().system:.2f} s in all)",
              file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
