"""``quad-gcs run``: the scripted tracking flight, and the recomputation of its report and plots.

Sequence (docs/groundstation.md): start quad-sitl and quad-autopilot as children on free UDP
ports (new ports and a retry if a child finds its port taken), record both links to
``sim.tlog`` and ``autopilot.tlog``, set the wind, upload the target path with speed 0, wait
for the pre-arm bit, arm, take off, TRACK, give the target its speed, fly ``--duration``
simulated seconds, land, wait for the disarm, stop both children (SIGTERM, wait, SIGKILL),
then compute ``report.json`` and the plots from the tlogs alone. The children are always
stopped, also on an error, SIGINT or SIGTERM.
"""

from __future__ import annotations

import contextlib
import ctypes
import datetime
import json
import math
import os
import platform
import signal
import subprocess
import sys
import time

from mavio.link import mavlink
from mavio.ports import free_udp_port, free_udp_ports   # free_udp_ports: bound at once; the runner retries if taken
from mavio.tlog import TlogWriter, read_tlog

from . import metrics, trajectory
from .client import AUTOPILOT_SYSTEM, SIM_SYSTEM, TARGET_SYSTEM, CommandDenied, GcsError, MavClient
from .commands import Result, upload_target

__all__ = ["run_flight", "recompute_report", "redraw", "free_udp_port", "free_udp_ports", "load_run", "ChildProcess"]

STARTUP_TIMEOUT_S = 30.0      # imports (numpy, OpenCV, filterpy) take a few seconds on a cold machine
PREARM_TIMEOUT_S = 60.0
STALL_TIMEOUT_S = 15.0        # wall seconds without simulated time advancing = a stuck simulator
PORT_ATTEMPTS = 3
RAMP_STEP_MPS = 0.1           # --target-accel: largest step of the target's speed


class Interrupted(Exception):
    pass


def _program(console_script: str, module: str) -> list[str]:
    script = os.path.join(os.path.dirname(sys.executable), console_script)
    if os.access(script, os.X_OK):
        return [script]
    return [sys.executable, "-c", f"import sys; from {module} import main; sys.exit(main())"]


def _die_with_parent() -> None:
    """Child-side: get SIGTERM if the ground station itself dies (Linux prctl PR_SET_PDEATHSIG)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except Exception:
        pass


class ChildProcess:
    """A program we started; :meth:`stop` always leaves no process behind."""

    def __init__(self, name: str, cmd: list[str], log_path: str, cpu: int | None = None):
        self.name = name
        self.cmd = cmd
        self.log_path = log_path
        self._log = open(log_path, "ab")
        self._log.write(("$ " + " ".join(cmd) + (f"   (on CPU {cpu})" if cpu is not None else "") + "\n").encode())
        self._log.flush()
        preexec = None
        if sys.platform.startswith("linux"):
            def preexec():
                _die_with_parent()
                if cpu is not None:
                    with contextlib.suppress(OSError):
                        os.sched_setaffinity(0, {cpu})   # before exec: every thread it starts inherits it
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True, preexec_fn=preexec)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self):
        return self.proc.poll()

    def log_tail(self, lines: int = 5) -> str:
        try:
            with open(self.log_path, "rb") as fh:
                text = fh.read().decode("utf-8", "replace")
        except OSError:
            return ""
        return " | ".join(text.strip().splitlines()[-lines:])

    def stop(self, timeout: float = 5.0) -> int | None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    self.proc.kill()
                self.proc.wait(5.0)
        self._log.close()
        return self.proc.returncode


def _version() -> dict:
    from importlib import metadata

    info = {"python": platform.python_version()}
    for dist in ("quadtrack", "pymavlink"):
        try:
            info[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            info[dist] = None
    try:
        repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        out = subprocess.run(["git", "-C", repo, "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        info["git"] = out.stdout.strip() or None
        dirty = subprocess.run(["git", "-C", repo, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
        info["git_dirty"] = bool(dirty.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        info["git"] = None
    return info


def _scenario(args) -> dict:
    return {"trajectory": args.trajectory, "speed_mps": args.speed,
            "size_m": args.size if args.size is not None else trajectory.DEFAULT_SIZES[args.trajectory],
            "wind_ne_mps": list(args.wind), "gust_mps": args.gust, "altitude_m": args.altitude,
            "duration_s": args.duration, "seed": args.seed, "frenet": args.frenet,
            "lockstep": not args.realtime, "video": bool(args.video),
            "params": dict(getattr(args, "param", None) or ()),
            "center_ne_m": list(getattr(args, "center", None) or (0.0, 0.0)),
            "target_accel_mps2": getattr(args, "target_accel", 0.0) or 0.0}


class _Flight:
    """The running children, the two clients and the tlogs of one run."""

    def __init__(self, args, run_dir: str):
        self.args = args
        self.run_dir = run_dir
        self.children: list[ChildProcess] = []
        self.vehicle: MavClient | None = None
        self.sim: MavClient | None = None
        self.ap_tlog = TlogWriter(os.path.join(run_dir, "autopilot.tlog"))
        self.sim_tlog = TlogWriter(os.path.join(run_dir, "sim.tlog"))
        self.notes: list[str] = []
        self.t_track_start = None
        self.t_flown = 0.0
        self._key = None            # the run's signing key (None: unsigned, --no-signing)
        self._key_dir = None        # a private folder holding a fresh key for the children
        self._cpu_claim = None      # the CPU reserved for the lockstep pair (--cpu auto)

    def _signing_key_path(self) -> str | None:
        """The key file the children get: quad-gcs --signing-key FILE, else a fresh key in a
        private temporary folder (removed at the end), or None with --no-signing."""
        if getattr(self.args, "no_signing", False):
            return None
        from mavio import signing

        from . import client

        given = getattr(self.args, "signing_key", None)
        if given and client.DEFAULT_SIGNING_KEY is not None:
            self._key = client.DEFAULT_SIGNING_KEY
            return os.path.abspath(given)
        if self._key_dir is None:
            import tempfile

            self._key_dir = tempfile.mkdtemp(prefix="quadtrack-key-")   # mode 0700
            self._key = signing.new_key()
            signing.write_key(os.path.join(self._key_dir, "signing.key"), self._key, comment="quad-gcs run: this run only")
        return os.path.join(self._key_dir, "signing.key")

    # --- processes ---------------------------------------------------------------------------
    def start(self) -> None:
        last_error = ""
        for attempt in range(PORT_ATTEMPTS):
            ports = dict(zip(("sim_ap", "control", "gcs"), free_udp_ports(3)))
            sitl_cmd = _program("quad-sitl", "sitl.app") + [
                "--autopilot", f"udpin:127.0.0.1:{ports['sim_ap']}",
                "--control", f"udpin:127.0.0.1:{ports['control']}", "--seed", str(self.args.seed)]
            if self.args.realtime:
                sitl_cmd += ["--speed", "1"]
            if self.args.video:
                sitl_cmd += ["--save-frames", os.path.join(self.run_dir, "frames")]
            ap_cmd = _program("quad-autopilot", "autopilot.app") + [
                "--sim", f"udpout:127.0.0.1:{ports['sim_ap']}", "--gcs", f"udpin:127.0.0.1:{ports['gcs']}"]
            key_path = self._signing_key_path()
            if key_path is not None:       # every link of the run signed (docs/reliability.md)
                sitl_cmd += ["--signing-key", key_path]
                ap_cmd += ["--signing-key", key_path]
            cpu = self._lockstep_cpu()
            self.children.append(ChildProcess("quad-sitl", sitl_cmd, os.path.join(self.run_dir, "sitl.log"), cpu))
            self.children.append(ChildProcess("quad-autopilot", ap_cmd, os.path.join(self.run_dir, "autopilot.log"),
                                              cpu))
            # background: the readers in SCHED_BATCH, so they do not preempt the lockstep pair
            # (the children are started above, by this thread: they keep the normal policy)
            self.vehicle = MavClient(f"udpout:127.0.0.1:{ports['gcs']}", tlog=self.ap_tlog, name="vehicle",
                                     signing_key=self._key, background=True)
            self.sim = MavClient(f"udpout:127.0.0.1:{ports['control']}", tlog=self.sim_tlog, name="sim",
                                 signing_key=self._key, background=True)
            try:
                self._wait_alive(self.sim, SIM_SYSTEM, "quad-sitl")
                self._wait_alive(self.vehicle, AUTOPILOT_SYSTEM, "quad-autopilot")
                self.ports = ports
                _dump(os.path.join(self.run_dir, "processes.json"),
                      {"ports": ports, "children": [{"name": c.name, "pid": c.pid, "cmd": c.cmd}
                                                    for c in self.children]})
                return
            except _PortTaken as exc:
                last_error = str(exc)
                self.notes.append(f"attempt {attempt + 1}: {exc}; retrying on new ports")
                self._teardown_processes()
        raise GcsError(f"could not start the children after {PORT_ATTEMPTS} attempts: {last_error}")

    def _wait_alive(self, client: MavClient, system: int, name: str) -> None:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < deadline:
            if client.alive(system):
                return
            for child in self.children:
                code = child.poll()
                if code is not None:
                    tail = child.log_tail()
                    if "in use" in tail.lower() or "port" in tail.lower() and code == 2:
                        raise _PortTaken(f"{child.name} exited {code}: {tail}")
                    raise GcsError(f"{child.name} exited with code {code} during start-up: {tail}")
            time.sleep(0.05)
        raise GcsError(f"no HEARTBEAT from {name} (system {system}) within {STARTUP_TIMEOUT_S:g} s; "
                       f"see {os.path.join(self.run_dir, name.split('-')[1] + '.log')}")

    def check_children(self) -> None:
        for child in self.children:
            code = child.poll()
            if code is not None:
                raise GcsError(f"{child.name} exited with code {code}: {child.log_tail()}")

    def _teardown_processes(self) -> None:
        for client in (self.vehicle, self.sim):
            if client is not None:
                drops = client.link.rx_drops()
                client.close()
                if drops or client.lost_frames:   # the tlogs then miss frames: said in the report
                    self.notes.append(f"{client.name} link: {client.lost_frames} frames lost (sequence gaps), "
                                      f"{drops or 0} datagrams dropped by the kernel (receive buffer full)")
        self.vehicle = self.sim = None
        for child in reversed(self.children):  # the autopilot first, then the simulator
            child.stop()
        self.children = []

    def _lockstep_cpu(self) -> int | None:
        """``--cpu``: the CPU both lockstep children share (docs/performance.md): ``auto``
        reserves a free one for the run (parallel runs take different ones; none free: not
        pinned), ``off`` leaves them to the scheduler, a number pins them there."""
        choice = getattr(self.args, "cpu", "off")
        if choice == "off" or self.args.realtime:
            return None
        if choice != "auto":
            return int(choice)
        if self._cpu_claim is None:
            from mavio.cpu import claim_cpu

            self._cpu_claim = claim_cpu()
        return self._cpu_claim.cpu

    def close(self) -> None:
        try:
            self._teardown_processes()
        finally:
            if self._cpu_claim is not None:
                self._cpu_claim.close()
                self._cpu_claim = None
            if self._key_dir is not None:       # the run's key dies with the run
                import shutil

                shutil.rmtree(self._key_dir, ignore_errors=True)
                self._key_dir = None
            self.ap_tlog.close()
            self.sim_tlog.close()

    # --- clocks ------------------------------------------------------------------------------
    def sim_time(self) -> float | None:
        m = self.sim.get(SIM_SYSTEM, "LOCAL_POSITION_NED")
        return None if m is None else m.time_boot_ms / 1000.0

    def wait_until(self, check, timeout_wall: float, what: str):
        """Poll ``check`` while watching the children and the simulated clock."""
        deadline = time.monotonic() + timeout_wall
        last_t, last_change = self.sim_time(), time.monotonic()
        while True:
            value = check()
            if value:
                return value
            self.check_children()
            now = time.monotonic()
            t = self.sim_time()
            if t != last_t:
                last_t, last_change = t, now
            elif now - last_change > STALL_TIMEOUT_S:
                raise GcsError(f"{what}: the simulated clock stopped at {t} s for {STALL_TIMEOUT_S:g} s")
            if now > deadline:
                raise GcsError(f"{what}: timed out after {timeout_wall:g} s " + self._state())
            time.sleep(0.02)

    def _state(self) -> str:
        v = self.vehicle
        pos = v.get(AUTOPILOT_SYSTEM, "LOCAL_POSITION_NED")
        texts = v.texts_since(0.0, AUTOPILOT_SYSTEM)[-3:]
        return (f"(mode {v.mode()}, armed {v.armed()}, height {(-pos.z if pos else float('nan')):.2f} m"
                + (f", last messages: {' | '.join(texts)}" if texts else "") + ")")

    # --- the flight --------------------------------------------------------------------------
    def fly(self, progress: bool) -> None:
        a, v, s = self.args, self.vehicle, self.sim
        self.request_version()
        for name, value in (("SIM_WIND_N", a.wind[0]), ("SIM_WIND_E", a.wind[1]), ("SIM_WIND_D", 0.0),
                            ("SIM_GUST", a.gust)):
            s.param_set(name, value, system=SIM_SYSTEM)
        try:
            v.param_set("TRK_FRENET", 1.0 if a.frenet == "on" else 0.0)
        except GcsError as exc:
            self.notes.append(f"--frenet {a.frenet} not applied: {exc}")
        for name, value in getattr(a, "param", None) or ():
            v.param_set(name, value)  # a refused value is an error: the scenario cannot be flown
        for name, value in getattr(a, "sim_param", None) or ():
            s.param_set(name, value, system=SIM_SYSTEM)   # before arming: the same flight as from the start
        # the full parameter lists go into the tlogs, so report.json's params are recomputable
        for client, system in ((v, AUTOPILOT_SYSTEM), (s, SIM_SYSTEM)):
            try:
                client.param_list(system=system, timeout=10.0)
            except GcsError as exc:
                self.notes.append(f"parameter list of system {system}: {exc}")
        points = trajectory.shape_path(a.trajectory, a.size, getattr(a, "center", None) or (0.0, 0.0))
        upload_target(s, points, 0.0)  # the target waits at the origin until TRACK
        self.wait_until(lambda: v.prearm_ok(), PREARM_TIMEOUT_S, "waiting for the pre-arm checks")
        v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0))
        self.wait_until(lambda: v.armed(), 5.0, "arming")
        v.command(mavlink.MAV_CMD_NAV_TAKEOFF, (math.nan,) * 6 + (a.altitude,))

        def at_height():
            pos = v.get(AUTOPILOT_SYSTEM, "LOCAL_POSITION_NED")
            return pos is not None and -pos.z >= a.altitude - 0.1 and v.mode() == "HOLD"
        self.wait_until(at_height, 120.0, "take-off")
        self._engage_track()
        self.t_track_start = self.sim_time()
        accel = getattr(a, "target_accel", 0.0) or 0.0
        if accel > 0.0 and a.speed > 0.0:
            self._ramp_target_speed(a.speed, accel)
        else:
            upload_target(s, points, a.speed)
        self._fly_duration(progress)
        v.command(mavlink.MAV_CMD_NAV_LAND, ())
        self.wait_until(lambda: v.armed() is False, 120.0, "landing")

    def request_version(self) -> None:
        with contextlib.suppress(GcsError):
            self.vehicle.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (148,), timeout=0.5, retries=1)
            self.vehicle.wait_for(lambda m: m.get_type() == "AUTOPILOT_VERSION", 1.0)

    def _engage_track(self) -> None:
        """DO_FOLLOW 201; the autopilot denies it until its target estimate is valid."""
        deadline = time.monotonic() + 30.0
        while True:
            try:
                self.vehicle.command(mavlink.MAV_CMD_DO_FOLLOW, (TARGET_SYSTEM,))
                break
            except CommandDenied as exc:
                if time.monotonic() > deadline:
                    raise GcsError(f"TRACK refused for 30 s: {exc}") from None
                self.check_children()
                time.sleep(0.5)
        self.wait_until(lambda: self.vehicle.mode() == "TRACK", 5.0, "switching to TRACK")

    def _ramp_target_speed(self, speed: float, accel: float) -> None:
        """--target-accel: raise SIM_TGT_SPEED along the path already uploaded, in steps of at
        most RAMP_STEP_MPS paced on the simulated clock, instead of a step to ``speed`` (no
        new upload: that would send the target back to waypoint 1 first). Never more than one
        step at a time: if this process is late (a busy host, while the lockstep simulation runs
        on), the target speeds up more gently, never in a jump."""
        t0 = self.t_track_start
        current = [0.0]

        def reached():
            want = min(speed, accel * max(0.0, self.sim_time() - t0), current[0] + RAMP_STEP_MPS)
            if want >= speed or want - current[0] >= RAMP_STEP_MPS - 1e-9:
                current[0] = self.sim.param_set("SIM_TGT_SPEED", want, system=SIM_SYSTEM).value
            return current[0] >= speed - 1e-6
        self.wait_until(reached, 20.0 * speed / accel + 60.0, "target speed ramp")

    def _fly_duration(self, progress: bool) -> None:
        a = self.args
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=a.duration, unit="sim s", desc="tracking", leave=True, mininterval=0.5,
                       bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} sim s [{elapsed}<{remaining}]")
        t0 = self.t_track_start
        last_mode = "TRACK"
        wall_budget = (a.duration * 3.0 + 60.0) if a.realtime else (a.duration * 20.0 + 120.0)
        try:
            def done():
                t = self.sim_time()
                nonlocal last_mode
                mode = self.vehicle.mode()
                if mode != last_mode:
                    self.notes.append(f"mode {last_mode} -> {mode} at {t:.2f} s sim")
                    last_mode = mode
                    if mode in ("STANDBY",) or self.vehicle.armed() is False:
                        raise GcsError(f"the vehicle left the flight: mode {mode}, armed {self.vehicle.armed()} "
                                       + self._state())
                self.t_flown = max(0.0, t - t0)
                if bar is not None:
                    bar.update(min(a.duration, self.t_flown) - bar.n)
                return self.t_flown >= a.duration
            self.wait_until(done, wall_budget, "tracking flight")
        finally:
            if bar is not None:
                bar.close()


class _PortTaken(GcsError):
    pass


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def run_flight(args) -> Result:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = args.out or os.path.join("runs", stamp)
    os.makedirs(run_dir, exist_ok=True)
    for name in ("autopilot.tlog", "sim.tlog"):
        with contextlib.suppress(FileNotFoundError):
            os.remove(os.path.join(run_dir, name))  # a re-used --out directory starts afresh
    scenario = _scenario(args)
    run_info = {"scenario": scenario, "version": _version(),
                "started": datetime.datetime.now().isoformat(timespec="seconds")}
    with open(os.path.join(run_dir, "run.json"), "w", encoding="utf-8") as fh:
        json.dump(run_info, fh, indent=2)
    progress = not args.no_progress and not args.json
    # SIGINT and SIGTERM both end the flight through the finally below. SIGINT explicitly:
    # a process started in the background by a non-interactive shell inherits it ignored.
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    old_int = signal.signal(signal.SIGINT, _raise_interrupt)
    flight = _Flight(args, run_dir)
    error = None
    status = "ok"
    wall0 = time.monotonic()
    try:
        flight.start()
        if not args.json:
            print(f"quad-gcs run: {args.trajectory} at {args.speed:g} m/s, {args.altitude:g} m, "
                  f"wind {args.wind[0]:g},{args.wind[1]:g} m/s, {args.duration:g} s "
                  f"({'real time' if args.realtime else 'lockstep'}); run dir {run_dir}", file=sys.stderr, flush=True)
        flight.fly(progress)
    except KeyboardInterrupt:
        status, error = "interrupted", "interrupted (SIGINT/SIGTERM)"
    except GcsError as exc:
        status, error = "error", str(exc)
    finally:
        try:
            flight.close()
        finally:
            signal.signal(signal.SIGTERM, old_term)
            signal.signal(signal.SIGINT, old_int)
    wall_total = time.monotonic() - wall0
    report = _write_report(run_dir, run_info, status, error, flight.notes, wall_total)
    files = []
    if not args.no_plots and status != "interrupted":
        try:
            files = redraw(run_dir, video=args.video, quiet=True).data.get("files", [])
        except Exception as exc:  # a plot must never hide the report
            flight.notes.append(f"plots failed: {exc}")
    text = summary_table(report) + f"\nreport: {os.path.join(run_dir, 'report.json')}"
    if files:
        text += "\nplots:  " + "\n        ".join(files)
    if status == "interrupted":
        return Result(False, f"interrupted; children stopped; tlogs in {run_dir}",
                      {"run_dir": run_dir, "report": report, "exit_code": 130})
    if error:
        return Result(False, f"{error}\n{text}", {"run_dir": run_dir, "report": report, "files": files})
    return Result(True, text, {"run_dir": run_dir, "report": report, "files": files})


def load_run(run_dir: str) -> metrics.RunData:
    paths = {n: os.path.join(run_dir, f"{n}.tlog") for n in ("autopilot", "sim")}
    for p in paths.values():
        if not os.path.exists(p):
            raise GcsError(f"{p}: no such tlog (is {run_dir} a run directory?)")
    return metrics.extract(read_tlog(paths["autopilot"]), read_tlog(paths["sim"]))


def _read_run_info(run_dir: str) -> dict:
    path = os.path.join(run_dir, "run.json")
    try:
        with open(path, encoding="utf-8") as fh:
            info = json.load(fh)
    except FileNotFoundError:
        return {"scenario": {}, "version": {}}
    except (OSError, ValueError) as exc:
        raise GcsError(f"{path}: unreadable run description ({exc})") from None
    if not isinstance(info, dict) or not isinstance(info.get("scenario", {}), dict):
        raise GcsError(f"{path}: field 'scenario' must be an object")
    return info


def _build_report(run_dir: str, run_info: dict, data: metrics.RunData) -> dict:
    scenario = run_info.get("scenario", {})
    altitude = scenario.get("altitude_m", 1.0)
    if not isinstance(altitude, (int, float)) or not math.isfinite(altitude):
        raise GcsError(f"{os.path.join(run_dir, 'run.json')}: field 'scenario.altitude_m' must be a number")
    figures = metrics.compute_report(data, float(altitude))
    params = {"autopilot": data.params.get(AUTOPILOT_SYSTEM, {}), "sim": data.params.get(SIM_SYSTEM, {})}
    report = {"scenario": scenario, "params": params, "version": dict(run_info.get("version", {}))}
    report.update(figures)
    return report


def _write_report(run_dir, run_info, status, error, notes, wall_total) -> dict:
    try:
        data = load_run(run_dir)
        report = _build_report(run_dir, run_info, data)
    except Exception as exc:  # an empty or truncated tlog must still give a report
        report = {"scenario": run_info.get("scenario", {}), "params": {}, "version": run_info.get("version", {})}
        notes = list(notes) + [f"report computation failed: {exc}"]
    report["status"] = status
    report["error"] = error
    report["notes"] = notes
    report.setdefault("timing", {})["run_wall_s"] = round(wall_total, 3)
    _dump(os.path.join(run_dir, "report.json"), report)
    return report


def _dump(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(obj, fh, indent=2, allow_nan=False, default=str)
        fh.write("\n")
    os.replace(tmp, path)


def recompute_report(run_dir: str) -> Result:
    """``quad-gcs report RUN_DIR``: report.json again from the tlogs (and run.json's scenario)."""
    info = _read_run_info(run_dir)
    report = _build_report(run_dir, info, load_run(run_dir))
    old_path = os.path.join(run_dir, "report.json")
    with contextlib.suppress(OSError, ValueError):
        with open(old_path, encoding="utf-8") as fh:
            old = json.load(fh)
        for key in ("status", "error", "notes"):
            if key in old:
                report[key] = old[key]
        if "run_wall_s" in old.get("timing", {}):
            report["timing"]["run_wall_s"] = old["timing"]["run_wall_s"]
    _dump(old_path, report)
    return Result(True, summary_table(report) + f"\nreport: {old_path}", {"report": report})


def redraw(run_dir: str, video: bool = False, quiet: bool = False) -> Result:
    """``quad-gcs plot RUN_DIR``: the PNGs (and with ``video`` the MP4) from the tlogs alone."""
    from . import plots

    info = _read_run_info(run_dir)
    data = load_run(run_dir)
    files = plots.make_plots(run_dir, data, info.get("scenario", {}))
    if video:
        path = plots.make_video(run_dir, data, info.get("scenario", {}))
        if path:
            files.append(path)
    return Result(True, "wrote " + ", ".join(files), {"files": files})


def summary_table(report: dict) -> str:
    def fmt(v, unit=""):
        if v is None:
            return "n/a"
        return f"{v:.3f}{unit}" if isinstance(v, float) else f"{v}{unit}"

    tr, al, es, ti = (report.get(k, {}) for k in ("tracking", "altitude", "estimation", "timing"))
    rows = [
        ("status", report.get("status", "ok")),
        ("tracking RMS error", fmt(tr.get("rms_m"), " m")),
        ("tracking max error", fmt(tr.get("max_m"), " m")),
        ("target in view", fmt(tr.get("in_view_pct"), " %")),
        ("loss events (>0.5 s)", fmt(tr.get("loss_events"))),
        ("altitude RMS error", fmt(al.get("rms_err_m"), " m")),
        ("attitude est. RMS", fmt(es.get("attitude_rms_deg"), " deg")),
        ("target rel. pos. est. RMS", fmt(es.get("rel_pos_rms_m"), " m")),
        ("height est. RMS", fmt(es.get("height_rms_m"), " m")),
        ("simulated / wall time", f"{fmt(ti.get('sim_s'), ' s')} / {fmt(ti.get('wall_s'), ' s')}"),
        ("real-time factor", fmt(ti.get("rtf"), "x")),
        ("real-time factor in TRACK", fmt(ti.get("track_rtf"), "x")),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    if report.get("error"):
        lines.append(f"{'error':<{width}}  {report['error']}")
    return "\n".join(lines)
