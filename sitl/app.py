"""quad-sitl: the simulated world as a program (see docs/sitl.md).

    quad-sitl [--vehicle FILE] [--world FILE] [--autopilot URL] [--control URL]
              [--lockstep | --speed N] [--seed N] [--save-frames DIR] [--physics-rate HZ]

Exit codes: 0 after SIGINT / SIGTERM (a clean stop), 2 for a bad argument, a bad vehicle or
world file, or a port that is already taken (one line on stderr, no traceback), 1 for an
internal error (with its traceback).
"""
from __future__ import annotations

import argparse
import csv
import os
import select
import signal
import sys
import time
from collections import deque
from pathlib import Path
from time import perf_counter, perf_counter_ns

from mavio.args import number_arg
from mavio.gcbooks import GcBooks
from mavio.link import LinkError, mavlink
from mavio.signing import KeyFileError, enable_signing, load_key, rejections
from mavio.spin import SpinWait, parse_spin_us
from mavio.timing import LatencyHistogram

from sitl.config import ConfigError
from sitl.link import AutopilotLink, ControlLink
from sitl.lockstep import FreeRunPacer, Lockstep
from sitl.mission import MissionPlan
from sitl.params import SimParams
from sitl.simulation import FrameOut, Simulation

__all__ = ["main", "Runner", "FrameSaver", "build_parser"]

DEFAULT_AUTOPILOT = "udpin:127.0.0.1:4560"
DEFAULT_CONTROL = "udpin:127.0.0.1:14560"
IDLE_WAIT_S = 0.1          # longest block in select: bounds the reaction to SIGTERM and heartbeats
STALL_AFTER_S = 1.0        # no echo for this long (wall): the actuator stream is announced stopped
SLOW_RESEND_S = 0.5        # ... and the sample is then resent at this interval
AUTOPILOT_LINK_ID, CONTROL_LINK_ID = 1, 2   # MAVLink 2 signing link ids of the two links
# lockstep: the cap of the adaptive spin for the echo (mavio.spin; docs/performance.md has the
# measurement behind it); the environment variable overrides it (benchmarks, quad-gcs run's children)
DEFAULT_SPIN_US = 500.0
SPIN_ENV = "QUADTRACK_SITL_SPIN_US"
CAMERA_LATENCY_ENV = "QUADTRACK_SITL_CAMERA_LATENCY_MS"   # --camera-latency-ms (benchmarks, quad-gcs run's children)
CAMERA_SYNC_ENV = "QUADTRACK_SITL_CAMERA_SYNC"   # "1": --camera-sync
SERVO_DELAY_ENV = "QUADTRACK_SITL_SERVO_DELAY"   # --servo-delay (benchmarks, quad-gcs run's children)
COPIES_BATCH_ENV = "QUADTRACK_SITL_COPIES_BATCH"  # the default of --copies-batch
COPIES_SYNC_ENV = "QUADTRACK_SITL_COPIES_SYNC"    # "1": --copies-sync
CONTROL_POLL_TICKS = 8     # service the control link every N ticks when it is not readable at a wait
# lockstep with an actuator latency: ticks built ahead of the echo at most. 2 (with N >= 2) leaves a
# frame due at the second to the waits, so its work could span two of the autopilot's turns:
# measured not to pay (the waits absorbed ~25 % of it, the rest was finished after the echo, on
# the critical path: frame ticks' mean 300-440 against 70-140 us one tick ahead; docs/performance.md)
MAX_AHEAD = 1


def _log(text: str) -> None:
    print(f"quad-sitl: {text}", file=sys.stderr, flush=True)


class FrameSaver:
    """``--save-frames DIR``: ``frame_000123.png`` per rendered frame and ``frames.csv``."""

    # qw..qz: the vehicle's attitude at capture (body -> NED), so that a camera node replaying
    # the folder (quad-camera) takes the moments on the floor plane as the onboard extractor did
    COLUMNS = ("index", "time_s", "detected", "u_px", "v_px", "length_px", "heading_rad", "bbox_w_px",
               "bbox_h_px", "area_px", "qw", "qx", "qy", "qz")

    def __init__(self, directory: str):
        import cv2  # only needed when saving

        self._cv2 = cv2
        self.dir = Path(directory)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            self._csv_file = open(self.dir / "frames.csv", "w", newline="", buffering=1 << 16)
        except OSError as exc:
            raise ConfigError(f"--save-frames {directory}: cannot write there: {exc.strerror}") from None
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(self.COLUMNS)
        self.frames = 0

    def path_for(self, index: int) -> Path:
        return self.dir / f"frame_{index:06d}.png"

    def save(self, fr: FrameOut) -> str:
        path = self.path_for(fr.index)
        self._cv2.imwrite(str(path), fr.image)
        f = fr.features
        q = tuple(repr(float(c)) for c in fr.quaternion)
        if f is None:
            self._csv.writerow((fr.index, f"{fr.time_usec * 1e-6:.6f}", 0, "", "", "", "", "", "", "") + q)
        else:
            self._csv.writerow((fr.index, f"{fr.time_usec * 1e-6:.6f}", 1, f"{f.u:.3f}", f"{f.v:.3f}",
                                f"{f.length_px:.3f}", f"{f.heading:.5f}", f"{f.bbox_w:g}", f"{f.bbox_h:g}",
                                f"{f.area_px:.2f}") + q)
        self.frames += 1
        return str(path)

    def close(self) -> None:
        if self._csv_file is not None:
            self._csv_file.flush()
            self._csv_file.close()
            self._csv_file = None


class Runner:
    """The main loop: one simulation, its autopilot link and its control link."""

    def __init__(self, sim: Simulation, ap: AutopilotLink, ctl: ControlLink, *, speed: float | None = None,
                 saver: FrameSaver | None = None, spin_s: float = 0.0, camera_sync: bool = False,
                 clock=time.monotonic):
        self.sim = sim
        self.ap = ap
        self.ctl = ctl
        self.speed = speed                # None: lockstep
        # lockstep: the ground stations' truth sample is built once the HIL_SENSOR is out
        # (Simulation.complete_truth), off the critical path
        sim.truth_after_send = speed is None
        self.saver = saver
        self.spin_s = spin_s
        # --spin-us: the spin budget's cap; the waiter learns the budget from the hand-off times
        self.spinner = SpinWait([ap.fileno(), ctl.fileno()], max_spin_s=spin_s) if spin_s > 0.0 else None
        # lockstep: a captured camera frame (with a camera latency) is rendered and searched in
        # stages while the loop waits for the echo (Simulation.camera_work, between polls of the
        # sockets: docs/sitl.md "The camera's latency"); where the loop would not spin (--spin-us 0,
        # the wait after a resend) a waiter that never spins does it. --camera-sync: none of it,
        # every frame finished at its publish tick (the same flight: a comparison)
        self.camera_idle = not camera_sync
        self.copies_sync = False          # --copies-sync: the copies at the post-send point (for comparison)
        self._work_waiter = SpinWait([ap.fileno(), ctl.fileno()], max_spin_s=0.0)
        self._echo_poll = select.poll()         # the autopilot link alone: is the echo there?
        self._echo_poll.register(ap.fileno(), select.POLLIN)
        # the stages' lengths: an echo that arrives during one is noticed when it ends
        self.camera_stages = LatencyHistogram()
        self.clock = clock
        self.stop = False
        p = sim.params
        self.lockstep = Lockstep(p["SIM_LOCKSTEP_TMO"], STALL_AFTER_S, SLOW_RESEND_S)
        p.add_listener(self._on_param)
        self._fds = [ap.fileno(), ctl.fileno()]
        self._tick = 0
        self._last_echo_wall = 0.0
        self._stream_stopped = False
        self.wall_start = 0.0
        self.stream_start: float | None = None   # wall time of the first autopilot HEARTBEAT
        # where the loop's time goes (seconds of perf_counter; printed on exit, docs/performance.md)
        self.cost_sample = self.cost_link = self.cost_physics = 0.0
        self.cpu_start = 0.0                     # CPU seconds used before the autopilot came
        self.gc_books = GcBooks()                # the cyclic collector's pauses while streaming
        # the lockstep critical path per tick: the echo read (wake-up) -> the next HIL_SENSOR sent
        self.critical_path = LatencyHistogram()
        self.critical_path_frames = LatencyHistogram()   # of it, the ticks that rendered a frame
        self._t_wake: float | None = None
        self._sent = None                        # lockstep: the latest sample sent (a resend's)
        # free-running: the pacer of the current autopilot, and the slips of the ones before it
        self.pacer: FreeRunPacer | None = None
        self.slips = 0
        self.slipped_s = 0.0
        self._ready: deque = deque()             # samples built ahead of the echo, not yet sent
        # the pipelined lockstep (an actuator latency): the next tick's compute, all ticks and those
        # with a frame, and how often the echo had come before it was done (printed on exit)
        self.ahead_work = LatencyHistogram()
        self.ahead_frames = LatencyHistogram()
        self.ahead_late = self.ahead_late_frames = 0

    def _on_param(self, name: str, value: float) -> None:
        if name == "SIM_LOCKSTEP_TMO":
            self.lockstep.timeout = value

    # --- messages --------------------------------------------------------------------------
    def _poll_control(self) -> None:
        self.ctl.poll()
        self.ctl.heartbeats(self.clock())

    def _autopilot_messages(self) -> bool:
        """Read the autopilot link; True if the pending lockstep sample was echoed."""
        advanced = False
        ap = self.ap
        for msg in ap.link.recv():
            kind = msg.get_type()
            if kind == "HIL_ACTUATOR_CONTROLS":
                if not ap.heard:
                    continue
                now = self.clock()
                if self.speed is None:
                    if not advanced and self.lockstep.echo(msg.time_usec):
                        ap.take_actuator(msg)
                        self._echoed(now)
                        advanced = True
                else:
                    ap.take_actuator(msg)
                    self._echoed(now)
            elif kind == "HEARTBEAT":
                addr = getattr(msg, "_link_addr", None)
                if not ap.heard or addr != ap.peer:
                    ap.heard = True
                    ap.peer = addr
                    # a new autopilot (or one back after the link was lost) starts disarmed: the
                    # commands of the old one still in the ESC link are dropped
                    ap.controls, ap.armed = (0.0,) * len(ap.controls), False
                    self.sim.reset_commands()
                    if self.stream_start is None:
                        self.sim.warm()          # the compiled physics, before the first sample
                        self.gc_books.start()   # the collector's pauses while streaming (mavio.gcbooks)
                        self.stream_start = self.clock()
                        self.cpu_start = _cpu_s()
                    self._last_echo_wall = self.clock()
                    self.ctl.event(f"autopilot link: heard system {msg.get_srcSystem()} at {addr[0]}:{addr[1]}"
                                   if addr else "autopilot link: heard an autopilot")
        return advanced

    def _echoed(self, now: float) -> None:
        self._last_echo_wall = now
        if self._stream_stopped:
            self._stream_stopped = False
            self.lockstep.stalled = False
            self.ctl.event("actuator stream resumed")

    def _check_peer(self) -> None:
        ap = self.ap
        if ap.heard and not ap.link.live_clients():
            ap.heard = False
            ap.peer = None
            self.ctl.event("autopilot link lost (silent for 5 s); waiting for a HEARTBEAT",
                           mavlink.MAV_SEVERITY_WARNING)

    def _wait(self, timeout: float) -> None:
        """Block until a socket is readable or ``timeout`` passes (never spins when idle)."""
        if timeout <= 0.0:
            return
        try:
            select.select(self._fds, [], [], min(timeout, IDLE_WAIT_S))
        except (OSError, ValueError, InterruptedError):
            pass

    # --- the loop ----------------------------------------------------------------------------
    def run(self) -> None:
        self.wall_start = self.clock()
        if self.speed is None:
            self._run_lockstep()
        else:
            self._run_free()

    def _send_control(self, out, defer: bool = False) -> None:
        """Truth, frames and LANDING_TARGET copies to the control link (and frames to disk).
        ``defer``: the copies go from the wait for the echo (ControlLink.defer_tick, _send_copies)."""
        ctl, saver = self.ctl, self.saver
        send = ctl.defer_tick if defer else ctl.send_tick
        if saver is None:
            send(out)
            return
        url = saver.save(out.frame) if out.frame is not None else ""
        send(out, url)

    def _send_copies(self) -> None:
        """The wait's first step: this tick's copies for the ground stations (one datagram),
        unless the echo is already there (then they wait for the next output: ControlLink).
        Not a step of the SpinWait's work: that one backs off when a yield finds the CPU
        shared, for the camera's stages, which compete with the peer; the copies must go
        anyway and cost the same now or later, and a ground station woken by them must not
        read as a CPU taken."""
        if not self._echo_poll.poll(0):
            self.ctl.flush()

    def _wait_for_autopilot(self) -> None:
        """Idle: no autopilot heard yet (or lost). Block in select, serve the control link."""
        self._poll_control()
        self._autopilot_messages()
        if not self.ap.heard:
            self._wait(IDLE_WAIT_S)

    def _run_lockstep(self) -> None:
        sim, ap, ls, clock = self.sim, self.ap, self.lockstep, self.clock
        while not self.stop:
            if not ap.heard:
                self._wait_for_autopilot()
                continue
            fresh = ls.pending is None
            if fresh:
                t0 = perf_counter()
                ready = self._ready
                # the sample built ahead (an actuator latency; its frame finished now if it was
                # left to the waits), else this tick's
                out = sim.finish_sample(ready.popleft()) if ready else sim.sample()
                t1 = perf_counter()
                ap.send_tick(out)
                t2 = perf_counter()
                if self._t_wake is not None:     # the critical path: echo read -> this sample out
                    ns = int((t2 - self._t_wake) * 1e9)
                    self.critical_path.add(ns)
                    if out.frame is not None:    # the ticks that publish a frame
                        self.critical_path_frames.add(ns)
                    self._t_wake = None
                ls.sent(out.time_usec, clock())
                self._sent = out                 # what a resend repeats (the loop may run ahead)
                # Everything below is for the ground stations and the books: the autopilot is
                # computing meanwhile (on the other CPU). The copies for the ground stations are
                # sent from the wait below (its first step, after a look for the echo); when that
                # step does not run (the echo first, a resend due) they go before anything else
                # the control link sends, at the latest here at the next tick, before its own
                # (ControlLink.defer_tick).
                copies = self.ctl.has_clients or self.saver is not None
                if copies:                       # with the truth left out of sample() (built ahead: there already)
                    self._send_control(sim.complete_truth() if sim.time_usec == out.time_usec else out,
                                       defer=not self.copies_sync)
                t3 = perf_counter()
                ahead = self._ahead_ticks(sim.servo_delay_ticks)
                if ahead:
                    # the actuator latency (SIM_SERVO_DELAY, N >= 1 ticks): the next periods' commands
                    # are here already, so the next tick (up to MAX_AHEAD) is computed now, while the
                    # autopilot computes its answer to this sample; its echo only queues the command
                    # and sends the sample built here (docs/sitl.md "The actuator latency")
                    sim.publish_later = ahead > 1
                    while len(ready) < ahead:
                        if ready and copies:
                            ready[-1] = sim.complete_truth()   # its truth, before the state moves on
                        t4 = perf_counter()
                        sim.step()
                        t5 = perf_counter()
                        nxt = sim.sample()
                        t6 = perf_counter()
                        ready.append(nxt)
                        self.cost_sample += t6 - t5
                        self.cost_physics += t5 - t4
                        self._ahead_books(nxt, int((t6 - t4) * 1e9))
                else:
                    sim.prepare()                # the next step's command-free part (the wind)
                    self.cost_physics += perf_counter() - t3
                self.cost_link += t3 - t1
                self.cost_sample += t1 - t0
                self._tick += 1
                if self._tick % CONTROL_POLL_TICKS == 0:
                    self._poll_control()
            # Wait for the echo: right after a new sample an adaptive spin (--spin-us, mavio.spin:
            # it saves the VM's sleep and cross-CPU wake-up when the autopilot answers fast, and
            # backs off to blocking when it does not pay), else block in select.
            # The ground stations' copies go first (_send_copies), then a captured camera frame's
            # stages run, between polls (the echo is noticed at most one step late).
            now = clock()
            wait = ls.time_to_resend(now)
            if wait > 0.0:
                if self.ctl.pending:
                    self._send_copies()
                if self.camera_idle and sim.camera_work_pending:
                    waiter = self.spinner if fresh and self.spinner is not None else self._work_waiter
                    waiter.wait(min(wait, IDLE_WAIT_S), self._camera_stage)
                elif fresh and self.spinner is not None:
                    self.spinner.wait(min(wait, IDLE_WAIT_S))
                else:
                    self._wait(wait)
                t_wake = perf_counter()
                if self._autopilot_messages():
                    self._t_wake = t_wake
                    self._advance()
                    continue
                now = clock()
            self.ctl.flush(hold=False)   # no echo yet (a resend due, a stall): the copies go now
            self._poll_control()
            if ls.check_stall(now):
                self._stream_stopped = True
                self.ctl.event(f"actuator stream stopped: no echo of time_usec {ls.pending} for "
                               f"{STALL_AFTER_S:g} s; resending every {SLOW_RESEND_S:g} s",
                               mavlink.MAV_SEVERITY_WARNING)
            self._check_peer()
            if ls.pending is not None and ls.time_to_resend(now) <= 0.0 and ap.heard:
                ap.send_hil_sensor(self._sent)   # the pending sample (the simulation may be a tick ahead)
                ls.resent(now)

    def _ahead_ticks(self, n: int) -> int:
        """How many ticks to build ahead of the echo with an actuator latency of ``n`` ticks: the
        period of tick k + a needs the command of sample k + a - n, here for a < n; at most
        MAX_AHEAD (a second would let a camera frame's work span two of the autopilot's turns),
        one with --save-frames (a frame's image is the renderer's until it is saved)."""
        if n <= 0:
            return 0
        return min(n, MAX_AHEAD if self.saver is None else 1)

    def _ahead_books(self, out, ns: int) -> None:
        """The pipelined tick's figures: how long the next tick took, and whether the echo was
        already waiting when it was ready (then quad-sitl, not the autopilot, set the pace)."""
        self.ahead_work.add(ns)
        late = bool(self._echo_poll.poll(0))
        self.ahead_late += late
        if out.frame is not None or self.sim.frame_held(out):
            self.ahead_frames.add(ns)
            self.ahead_late_frames += late

    def ahead_summary(self) -> str:
        w, f = self.ahead_work, self.ahead_frames
        return (f"next tick computed before the echo: {w.summary()}; the echo already there when it was ready on "
                f"{self.ahead_late} of {w.count} ticks; the ticks with a camera frame: {f.summary()}, the echo "
                f"already there on {self.ahead_late_frames} of {f.count}")

    def _camera_stage(self) -> bool:
        """One stage of the camera's work (Simulation.camera_work), timed; True while more is left."""
        t0 = perf_counter_ns()
        more = self.sim.camera_work()
        self.camera_stages.add(perf_counter_ns() - t0)
        return more

    def _advance(self) -> None:
        """The echo of the pending sample came: its command enters the ESC link. Without an
        actuator latency it drives the period of that sample now; with one the period ran
        already (the loop is a tick ahead) and the command waits its N ticks in the link."""
        t0 = perf_counter()
        sim, ap = self.sim, self.ap
        if sim.time_usec == self._sent.time_usec:
            sim.advance(ap.controls, ap.armed)
        else:
            sim.command(ap.controls, ap.armed, self._sent.time_usec)
        self.cost_physics += perf_counter() - t0

    def cost_summary(self) -> str:
        """Milliseconds of the loop's own compute per simulated second, by part."""
        sim_s = self.sim.time_s
        if sim_s <= 0.0:
            return "no simulated time"
        cam = self.sim.camera_s
        ms = 1e3 / sim_s
        # the camera time spent in the waits (camera_work) was never in the sample's
        idle = self.sim.camera_idle_s
        return (f"physics {self.cost_physics * ms:.1f} ms, sensors {(self.cost_sample - cam + idle) * ms:.1f} ms, "
                f"camera {cam * ms:.1f} ms ({self.sim.frame_index} frames, {self.sim.frames_skipped} not drawn), link {self.cost_link * ms:.1f} ms "
                f"per simulated s")

    def camera_summary(self) -> str:
        """Where the camera's work was done (docs/sitl.md "The camera's latency")."""
        sim = self.sim
        sim_s = max(sim.time_s, 1e-9)
        return (f"latency {sim.camera_latency_us / 1000.0:g} ms; {sim.camera_idle_s * 1e3 / sim_s:.1f} of "
                f"{sim.camera_s * 1e3 / sim_s:.1f} ms per simulated s done while waiting for the echo, in "
                f"{sim.camera_idle_stages} stages" + (" (--camera-sync: none)" if not self.camera_idle else
                                                      f" ({self.camera_stages.summary()})"))

    def _run_free(self) -> None:
        sim, ap, clock = self.sim, self.ap, self.clock
        pacer = None
        while not self.stop:
            if not ap.heard:
                self._wait_for_autopilot()
                if pacer is not None:            # its slips stay in the books
                    self.slips += pacer.slips
                    self.slipped_s += pacer.slipped_s
                pacer = self.pacer = None
                continue
            now = clock()
            if pacer is None:
                pacer = self.pacer = FreeRunPacer(self.speed, now, sim.time_s)
                self._last_echo_wall = now
            wait = pacer.wait_time(sim.time_s, now)
            if wait > 0.0:
                self._wait(wait)
                self._autopilot_messages()
                self._poll_control()
                continue
            t0 = perf_counter()
            out = sim.sample()
            t1 = perf_counter()
            ap.send_tick(out)
            if self.ctl.has_clients or self.saver is not None:
                self._send_control(out)
            self._autopilot_messages()
            t2 = perf_counter()
            sim.advance(ap.controls, ap.armed)
            self.cost_physics += perf_counter() - t2
            self.cost_link += t2 - t1
            self.cost_sample += t1 - t0
            self._tick += 1
            if self._tick % CONTROL_POLL_TICKS == 0:
                self._poll_control()
                now = clock()
                if not self._stream_stopped and now - self._last_echo_wall > STALL_AFTER_S:
                    self._stream_stopped = True
                    self.ctl.event(f"actuator stream stopped: no HIL_ACTUATOR_CONTROLS for {STALL_AFTER_S:g} s; "
                                   f"using the last command", mavlink.MAV_SEVERITY_WARNING)
                self._check_peer()


def _cpu_s() -> float:
    """User + system CPU seconds of this process (the benchmark's load-independent figure)."""
    t = os.times()
    return t.user + t.system


def _peak_rss_mb() -> float:
    from mavio.procstat import peak_rss_mb

    return peak_rss_mb()     # this program's own (ru_maxrss keeps a parent's across exec)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="quad-sitl", description="quadtrack simulator: the world, over MAVLink.")
    ap.add_argument("--vehicle", metavar="FILE", help="vehicle file (default: the packaged plus100g.toml)")
    ap.add_argument("--world", metavar="FILE", help="world file (default: the packaged worlds/default.toml)")
    ap.add_argument("--autopilot", metavar="URL", default=DEFAULT_AUTOPILOT,
                    help=f"autopilot link (default {DEFAULT_AUTOPILOT})")
    ap.add_argument("--control", metavar="URL", default=DEFAULT_CONTROL,
                    help=f"simulation-control link for ground stations (default {DEFAULT_CONTROL})")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="lockstep with the autopilot (the default)")
    mode.add_argument("--speed", type=number_arg("--speed", 0.0, 1000.0, open_low=True), metavar="N", help="free-running at N x wall time (1 = real time)")
    ap.add_argument("--seed", type=number_arg("--seed", 0, 16777216, whole=True), default=None, help="seed of every noise generator (default SIM_SEED = 0)")
    ap.add_argument("--save-frames", metavar="DIR", help="write frame_000123.png per frame and frames.csv")
    ap.add_argument("--physics-rate", type=number_arg("--physics-rate", 100.0, 20000.0, unit="Hz"), metavar="HZ", help="physics rate (default: the world file's)")
    ap.add_argument("--spin-us", type=parse_spin_us, default=os.environ.get(SPIN_ENV, str(DEFAULT_SPIN_US)), metavar="US",
                    help="lockstep: spin for the echo at most this long before blocking; the budget adapts "
                         "to the hand-off times and backs off when spinning does not pay (mavio.spin; default "
                         f"{DEFAULT_SPIN_US:g}, or ${SPIN_ENV})")
    ap.add_argument("--camera-latency-ms", type=number_arg("--camera-latency-ms", 0.0, 200.0, unit="ms"), metavar="MS", default=os.environ.get(CAMERA_LATENCY_ENV),
                    help="the camera's latency, capture to LANDING_TARGET (stamped with the capture time): sets "
                         "SIM_CAM_LAT_MS at start (default: the vehicle file's [camera] latency_ms, or "
                         f"${CAMERA_LATENCY_ENV}); lockstep renders the frame meanwhile, while waiting for the echo")
    ap.add_argument("--camera-sync", action="store_true", default=os.environ.get(CAMERA_SYNC_ENV, "") == "1",
                    help="lockstep: no camera work while waiting for the echo, each frame finished at its publish "
                         f"tick (the same flight; for comparison; or ${CAMERA_SYNC_ENV}=1)")
    ap.add_argument("--servo-delay", type=number_arg("--servo-delay", 0.0, 0.1, unit="s"), metavar="S", default=os.environ.get(SERVO_DELAY_ENV),
                    help="the actuator latency: a command drives the motors this many seconds (whole IMU periods) "
                         "after the sample it answers; sets SIM_SERVO_DELAY at start (default: the vehicle file's "
                         f"[esc] delay_s, or ${SERVO_DELAY_ENV}); lockstep with >= one period computes the next "
                         "tick while the autopilot computes")
    ap.add_argument("--copies-batch", type=number_arg("--copies-batch", 1, 32, unit="ticks", whole=True), default=os.environ.get(COPIES_BATCH_ENV, "1"), metavar="N",
                    help="lockstep: the ground stations' truth and frame copies of up to N ticks in one datagram "
                         "(fewer wake-ups of the ground stations; anything else the control link sends, a stall "
                         f"or the exit send them first; default 1: one datagram a tick, or ${COPIES_BATCH_ENV})")
    ap.add_argument("--copies-sync", action="store_true", default=os.environ.get(COPIES_SYNC_ENV, "") == "1",
                    help="lockstep: the ground stations' copies sent right after the sample, not from the wait "
                         f"for the echo (the same stream; for comparison; or ${COPIES_SYNC_ENV}=1)")
    ap.add_argument("--signing-key", metavar="FILE", default=None,
                    help="sign both links with this MAVLink 2 key and refuse unsigned, wrongly signed and "
                         "replayed frames (key file format: docs/reliability.md; quad-gcs signing setup)")
    ap.add_argument("--board", nargs="?", const="px4", choices=("px4", "ardupilot"), default=None,
                    help="play a flight-control board on the autopilot link (serial or UDP): it streams "
                         "HIGHRES_IMU, ATTITUDE_QUATERNION, OPTICAL_FLOW_RAD, DISTANCE_SENSOR, takes "
                         "SET_ATTITUDE_TARGET and closes the attitude and rate loops (free-running; "
                         "docs/hardware.md)")
    ap.add_argument("--board-heading", type=number_arg("--board-heading", -180.0, 180.0, unit="degrees"), default=0.0, metavar="DEG",
                    help="--board: the board's heading minus the true heading (its declination setting)")
    ap.add_argument("--camera-out", metavar="URL",
                    help="--board: send each frame's LANDING_TARGET there as the camera node (system 1, "
                         "component 100) would, e.g. udpout:127.0.0.1:14580")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import cv2

    # one OpenCV thread: a frame (or the tracking window) is too small for a second thread's
    # wake-up to pay on this kind of VM, and the other CPU belongs to the autopilot and the
    # ground station (docs/performance.md)
    cv2.setNumThreads(1)
    try:
        from sitl.vehicle import load_vehicle
        from sitl.world import load_world

        vehicle = load_vehicle(args.vehicle)
        world = load_world(args.world)
        if args.physics_rate is not None:
            world = world.with_physics_rate(args.physics_rate)
        seed = args.seed if args.seed is not None else 0
        params = SimParams({"SIM_SEED": seed, "SIM_TGT_SPEED": world.target.speed_mps,
                            "SIM_FLOOR_TEX": 1.0 if world.floor_textured else 0.0})
        if args.camera_latency_ms is not None:
            params.set("SIM_CAM_LAT_MS", args.camera_latency_ms)
        if args.servo_delay is not None:
            params.set("SIM_SERVO_DELAY", args.servo_delay)
        sim = Simulation(vehicle, world, seed, params)
    except ConfigError as exc:
        _log(str(exc))
        return 2

    def on_mission(plan: MissionPlan | None) -> None:
        if plan is None:
            sim.target.clear_path()
            return
        sim.target.set_path(plan.waypoints)
        params.set("SIM_TGT_SPEED", plan.speed)   # the target's speed follows via the listener

    key = None
    if args.signing_key:
        if args.board:
            _log("--signing-key is not supported with --board yet (a board's link is the board's business)")
            return 2
        try:
            key = load_key(args.signing_key, warn=lambda t: _log(f"warning: {t}"))
        except KeyFileError as exc:
            _log(str(exc))
            return 2
    if args.board:
        if args.lockstep:
            _log("--board runs free (a board does not lockstep): use --speed N, not --lockstep")
            return 2
        from sitl.board import run_board

        for note in sim.config_notes:
            _log(note)
        if sim.servo_delay_ticks:   # the board's motor outputs go through the same ESC link (Simulation.advance)
            _log(f"actuator latency {sim.servo_delay_ticks} ticks")
        return run_board(args, sim, vehicle, on_mission, world, _log)
    if args.camera_out:
        _log("--camera-out needs --board (without it the LANDING_TARGET goes to the autopilot link)")
        return 2

    ap_link = ctl = saver = None
    try:
        ap_link = AutopilotLink(args.autopilot)
        ctl = ControlLink(args.control, params, on_mission, world.origin, log=_log)
        if args.save_frames:
            saver = FrameSaver(args.save_frames)
    except LinkError as exc:   # PortInUseError included
        _log(f"cannot start: {exc}")
        for link in (ap_link, ctl):
            if link is not None:
                link.link.close()
        return 2
    except ConfigError as exc:
        _log(str(exc))
        ap_link.link.close()
        ctl.close()
        return 2

    if key is not None:
        enable_signing(ap_link.link, key, AUTOPILOT_LINK_ID)
        enable_signing(ctl.link, key, CONTROL_LINK_ID, extra_encoders=(ctl.mav201,))

    def rejected_input() -> dict[str, int]:
        links = (ap_link.link, ctl.link)
        out = {"rx_bad": sum(l.stats["rx_bad"] for l in links), "rx_foreign": sum(l.stats["rx_foreign"] for l in links)}
        for name, short in (("unsigned", "unsigned"), ("bad_signature", "bad_sig"), ("replayed", "replayed")):
            out[short] = sum(rejections(l)[name] for l in links)
        return out

    ctl.rejected_input = rejected_input
    if saver is not None:
        sim.full_frames = True      # saved frames are whole (otherwise only the tracking window is drawn)
    runner = Runner(sim, ap_link, ctl, speed=args.speed, saver=saver, spin_s=args.spin_us * 1e-6,
                    camera_sync=args.camera_sync)
    if args.speed is None:
        ctl.batch_ticks = args.copies_batch      # free-running sends each tick's copies at once
        runner.copies_sync = args.copies_sync

    def on_signal(signum, frame):
        runner.stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    for note in sim.config_notes:
        _log(note)
    mode = "lockstep" if args.speed is None else f"free-running at {args.speed:g}x"
    _log(f"{mode}, autopilot link {args.autopilot}, control {args.control}, "
         f"vehicle {Path(vehicle.path).name}, world {Path(world.path).name}, seed {seed}, "
         f"actuator latency {sim.servo_delay_ticks} ticks")
    code = 0
    try:
        runner.run()
    except Exception:   # a bug, not a user error: say so, with the traceback, and exit 1
        import traceback

        _log("internal error, stopping:")
        traceback.print_exc()
        code = 1
    finally:
        start = runner.stream_start if runner.stream_start is not None else runner.wall_start
        wall = max(time.monotonic() - start, 1e-9)
        if saver is not None:
            saver.close()
        try:
            ctl.statustext(mavlink.MAV_SEVERITY_NOTICE, "quad-sitl stopping")
        except Exception:
            pass
        ap_link.link.close()
        ctl.close()
        sim_s = sim.time_s
        _log(f"stopped at {sim_s:.3f} s simulated in {wall:.1f} s wall since the autopilot came "
             f"({sim_s / wall:.1f}x real time), {runner.lockstep.resends} resends")
        if args.speed is not None:
            p = runner.pacer
            slips = runner.slips + (p.slips if p is not None else 0)
            slipped = runner.slipped_s + (p.slipped_s if p is not None else 0.0)
            _log(f"free-running pacer: {slips} slips, {slipped:.3f} s of wall time given up (the clock fell "
                 f"behind by more than its catch-up and went on from there: docs/sitl.md)")
        _log(f"cost: {runner.cost_summary()}; peak RSS {_peak_rss_mb():.0f} MB; "
             f"CPU {_cpu_s() - runner.cpu_start:.2f} s since the autopilot came "
             f"(user {os.times().user:.2f} s, system {os.times().system:.2f} s in all)")
        if runner.stream_start is not None:
            _log(f"garbage collector since the autopilot came: {runner.gc_books.summary()}")
        if runner.critical_path.count:
            _log(f"critical path (echo read -> next HIL_SENSOR sent): {runner.critical_path.summary()}")
            _log(f"critical path of the ticks with a camera frame: {runner.critical_path_frames.summary()}")
        _log(f"camera: {runner.camera_summary()}")
        if runner.ahead_work.count:
            _log(f"pipelined lockstep (actuator latency {sim.servo_delay_ticks} ticks at exit): "
                 f"{runner.ahead_summary()}")
        d = ctl.deferred
        if d["in_wait"] or d["late"]:
            _log(f"ground-station copies: {d['in_wait']} ticks sent from the wait for the echo, "
                 f"{d['late']} later (the echo first), in {ctl.datagrams} datagrams")
        sp = runner.spinner
        if sp is not None:
            _log(f"lockstep wait: spin cap {args.spin_us:g} us, learnt budget {sp.budget_s * 1e6:.0f} us; "
                 + ", ".join(f"{k} {v}" for k, v in sp.stats.items()))
        _log("rejected input: " + ", ".join(f"{k} {v}" for k, v in rejected_input().items()))
    return code


if __name__ == "__main__":
    sys.exit(main())
