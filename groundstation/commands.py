"""The quad-gcs commands. Each takes the parsed arguments and returns a :class:`Result`
(one line for people, a dict for ``--json``) or raises :class:`GcsError` with the reason.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field

from mavio.link import mavlink
from mavio.tlog import TlogWriter

from .client import (AUTOPILOT_SYSTEM, MODES, PX4_MAIN_AUTO, SIM_SYSTEM, TARGET_SYSTEM,
                     GcsError, MavClient, mission_result_name, mode_name)
from . import trajectory

__all__ = ["Result", "COMMANDS", "read_param_file", "write_param_file", "status_snapshot", "format_status"]


@dataclass
class Result:
    ok: bool
    message: str
    data: dict = field(default_factory=dict)


def _vehicle(args, tlog=None) -> MavClient:
    client = MavClient(args.vehicle_url, tlog=tlog, name="vehicle")
    try:
        client.wait_heartbeat(AUTOPILOT_SYSTEM, args.timeout, what="vehicle")
    except GcsError:
        client.close()
        raise
    return client


def _sim(args, system: int = SIM_SYSTEM, tlog=None) -> MavClient:
    client = MavClient(args.sim_url, tlog=tlog, name="sim")
    try:
        client.wait_heartbeat(system, args.timeout, what="simulator" if system == SIM_SYSTEM else "ground target")
    except GcsError:
        client.close()
        raise
    return client


# --- status / watch ----------------------------------------------------------------------------

def status_snapshot(c: MavClient) -> dict:
    """What a ground station shows, from the latest messages of the autopilot."""
    hb = c.get(AUTOPILOT_SYSTEM, "HEARTBEAT")
    att = c.get(AUTOPILOT_SYSTEM, "ATTITUDE")
    pos = c.get(AUTOPILOT_SYSTEM, "LOCAL_POSITION_NED")
    st = c.get(AUTOPILOT_SYSTEM, "SYS_STATUS")
    lt = c.get(AUTOPILOT_SYSTEM, "LANDING_TARGET")
    snap: dict = {"connected": c.alive(AUTOPILOT_SYSTEM)}
    if hb is not None:
        snap["mode"] = mode_name(hb.custom_mode)
        snap["armed"] = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    if pos is not None:
        snap["position_ned_m"] = [round(pos.x, 3), round(pos.y, 3), round(pos.z, 3)]
        snap["height_m"] = round(-pos.z, 3)
        snap["time_s"] = pos.time_boot_ms / 1000.0
    if att is not None:
        snap["attitude_deg"] = [round(math.degrees(a), 1) for a in (att.roll, att.pitch, att.yaw)]
    if st is not None:
        snap["prearm_ok"] = bool(st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        snap["battery_v"] = round(st.voltage_battery / 1000.0, 2) if st.voltage_battery != 65535 else None
        snap["battery_pct"] = st.battery_remaining if st.battery_remaining >= 0 else None
    # The autopilot streams LANDING_TARGET only while its target estimate is valid.
    fresh = lt is not None and pos is not None and abs(pos.time_boot_ms * 1000 - lt.time_usec) < 500_000
    snap["target_in_view"] = bool(fresh)
    if fresh:
        snap["target_rel_ned_m"] = [round(lt.x, 3), round(lt.y, 3), round(lt.z, 3)]
    total = c.received_frames + c.lost_frames
    snap["link_loss_pct"] = round(100.0 * c.lost_frames / total, 2) if total else 0.0
    return snap


def format_status(s: dict) -> str:
    parts = [f"mode {s.get('mode', '?')}", "armed" if s.get("armed") else "disarmed"]
    if "position_ned_m" in s:
        n, e, d = s["position_ned_m"]
        parts.append(f"pos N {n:+.2f} E {e:+.2f} D {d:+.2f} m")
    if "attitude_deg" in s:
        r, p, y = s["attitude_deg"]
        parts.append(f"att r {r:+.1f} p {p:+.1f} y {y:+.1f} deg")
    parts.append("target in view" if s.get("target_in_view") else "no target")
    if "prearm_ok" in s:
        parts.append("pre-arm ok" if s["prearm_ok"] else "pre-arm failing")
    if s.get("battery_v") is not None:
        parts.append(f"battery {s['battery_v']:.2f} V")
    parts.append(f"link loss {s.get('link_loss_pct', 0.0):.1f}%")
    return ", ".join(parts)


def cmd_status(args) -> Result:
    with _vehicle(args) as c:
        # give the slower streams (SYS_STATUS 1 Hz) a chance to arrive
        c.wait_state(lambda: c.get(AUTOPILOT_SYSTEM, "SYS_STATUS") and c.get(AUTOPILOT_SYSTEM, "ATTITUDE"), 1.5)
        snap = status_snapshot(c)
    return Result(True, format_status(snap), snap)


def cmd_watch(args) -> Result:
    interactive = sys.stdout.isatty() and not args.json
    with _vehicle(args) as c:
        t_end = None if args.duration is None else time.monotonic() + args.duration
        seen_texts = 0
        lines = 0
        try:
            while t_end is None or time.monotonic() < t_end:
                snap = status_snapshot(c)
                texts = list(c.statustexts)
                new = texts[seen_texts:] if len(texts) >= seen_texts else texts
                seen_texts = len(texts)
                if args.json:
                    snap["statustext"] = [t for _, _, t in new]
                    print(json.dumps(snap), flush=True)
                elif interactive:
                    out = "\r\x1b[2K" + format_status(snap)
                    for _, system, text in new:
                        out = f"\r\x1b[2K[{system}] {text}\n" + out
                    sys.stdout.write(out)
                    sys.stdout.flush()
                else:
                    for _, system, text in new:
                        print(f"[{system}] {text}")
                    print(format_status(snap), flush=True)
                lines += 1
                time.sleep(args.interval)
        except KeyboardInterrupt:
            pass
        if interactive:
            sys.stdout.write("\n")
    return Result(True, f"watched {lines} updates", {"updates": lines, "quiet": True})


# --- mode commands -----------------------------------------------------------------------------

def _wait_mode(c: MavClient, name: str, timeout: float) -> None:
    if c.wait_state(lambda: c.mode() == name, timeout) is None:
        raise GcsError(f"command accepted but the mode is {c.mode()} after {timeout:g} s (expected {name})")


def cmd_arm(args) -> Result:
    with _vehicle(args) as c:
        c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 21196 if args.force else 0))
        if c.wait_state(lambda: c.armed(), 3.0) is None:
            raise GcsError("ARM accepted but the HEARTBEAT still says disarmed after 3 s")
        return Result(True, f"armed (mode {c.mode()})", {"armed": True, "mode": c.mode()})


def cmd_disarm(args) -> Result:
    with _vehicle(args) as c:
        c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, 21196 if args.force else 0))
        if c.wait_state(lambda: c.armed() is False, 3.0) is None:
            raise GcsError("DISARM accepted but the HEARTBEAT still says armed after 3 s")
        return Result(True, f"disarmed (mode {c.mode()})", {"armed": False, "mode": c.mode()})


def _height(c: MavClient):
    pos = c.get(AUTOPILOT_SYSTEM, "LOCAL_POSITION_NED")
    return None if pos is None else -pos.z


def cmd_takeoff(args) -> Result:
    alt = math.nan if args.altitude is None else float(args.altitude)
    with _vehicle(args) as c:
        c.command(mavlink.MAV_CMD_NAV_TAKEOFF, (math.nan,) * 6 + (alt,))
        if args.no_wait:
            return Result(True, f"take-off accepted (mode {c.mode()})", {"mode": c.mode()})
        # The autopilot climbs and switches to HOLD at the take-off height.
        def there():
            h = _height(c)
            if h is None:
                return False
            if math.isfinite(alt):
                return h >= alt - 0.1 and c.mode() != "TAKEOFF"
            return c.mode() == "HOLD"
        if c.wait_state(there, args.wait_timeout) is None:
            h = _height(c)
            raise GcsError(f"take-off: height {h if h is not None else float('nan'):.2f} m, mode {c.mode()} "
                           f"after {args.wait_timeout:g} s")
        h = _height(c)
        return Result(True, f"airborne at {h:.2f} m (mode {c.mode()})", {"height_m": round(h, 3), "mode": c.mode()})


def _mode_command(args, command, params, want, label) -> Result:
    with _vehicle(args) as c:
        c.command(command, params)
        _wait_mode(c, want, 3.0)
        return Result(True, f"{label}: mode {want}", {"mode": want})


def cmd_track(args) -> Result:
    return _mode_command(args, mavlink.MAV_CMD_DO_FOLLOW, (TARGET_SYSTEM,), "TRACK", "tracking system 201")


def cmd_hold(args) -> Result:
    return _mode_command(args, mavlink.MAV_CMD_NAV_LOITER_UNLIM, (), "HOLD", "holding")


def cmd_mode(args) -> Result:
    name = args.name.upper()
    if name not in MODES:
        raise GcsError(f"unknown mode {args.name!r} (choose from {', '.join(MODES)})")
    return _mode_command(args, mavlink.MAV_CMD_DO_SET_MODE, (1, PX4_MAIN_AUTO, MODES[name]), name, "mode set")


def cmd_land(args) -> Result:
    with _vehicle(args) as c:
        c.command(mavlink.MAV_CMD_NAV_LAND, ())
        if args.no_wait:
            return Result(True, f"landing (mode {c.mode()})", {"mode": c.mode()})
        if c.wait_state(lambda: c.armed() is False, args.wait_timeout) is None:
            raise GcsError(f"land: still armed after {args.wait_timeout:g} s (mode {c.mode()}, "
                           f"height {_height(c) or 0.0:.2f} m)")
        return Result(True, f"landed and disarmed (mode {c.mode()})", {"armed": False, "mode": c.mode()})


# --- parameters --------------------------------------------------------------------------------

def read_param_file(path: str) -> list[tuple[str, float]]:
    """MAVProxy's format: ``NAME VALUE`` per line (comma or whitespace), ``#`` comments."""
    lines = trajectory.read_text_lines(path, "parameter file", GcsError)
    out = []
    for lineno, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        cols = text.replace(",", " ").split()
        if len(cols) != 2:
            raise GcsError(f"{path}:{lineno}: expected 'NAME VALUE', got {raw.strip()!r}")
        name, value_text = cols
        if len(name) > 16:
            raise GcsError(f"{path}:{lineno}: parameter name {name!r} longer than 16 characters")
        try:
            value = float(value_text)
        except ValueError:
            raise GcsError(f"{path}:{lineno}: value of {name} is not a number: {value_text!r}") from None
        if not math.isfinite(value):
            raise GcsError(f"{path}:{lineno}: value of {name} must be finite, got {value_text!r}")
        out.append((name, value))
    return out


def write_param_file(path: str, values: dict[str, float], header: str) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(f"# {header}\n")
        for name in sorted(values):
            fh.write(f"{name} {values[name]:.9g}\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _param_client(args):
    if args.sim:
        return _sim(args), SIM_SYSTEM
    return _vehicle(args), AUTOPILOT_SYSTEM


def cmd_param(args) -> Result:
    if args.action == "load":
        entries = read_param_file(args.file)  # before connecting: a bad file fails fast
    c, system = _param_client(args)
    with c:
        if args.action == "list":
            values = c.param_list(system=system, timeout=max(5.0, args.timeout))
            text = "\n".join(f"{n:<16} {v:.9g}" for n, v in values.items())
            return Result(True, text + f"\n{len(values)} parameters from system {system}",
                          {"system": system, "params": values})
        if args.action == "get":
            pv = c.param_get(args.name, system=system)
            return Result(True, f"{pv.name} = {pv.value:.9g}", {"name": pv.name, "value": pv.value})
        if args.action == "set":
            before = None
            try:
                before = c.param_get(args.name, system=system).value
            except GcsError:
                pass  # param_set below gives the reason
            pv = c.param_set(args.name, args.value, system=system)
            was = f" (was {before:.9g})" if before is not None else ""
            return Result(True, f"{pv.name} = {pv.value:.9g}{was}", {"name": pv.name, "value": pv.value, "previous": before})
        if args.action == "save":
            if args.file:
                values = c.param_list(system=system, timeout=max(5.0, args.timeout))
                write_param_file(args.file, values, f"quad-gcs param save, system {system}, {time.strftime('%Y-%m-%d %H:%M:%S')}")
                return Result(True, f"saved {len(values)} parameters of system {system} to {args.file}",
                              {"file": args.file, "count": len(values)})
            c.command(mavlink.MAV_CMD_PREFLIGHT_STORAGE, (1, 0), system=system)
            return Result(True, f"system {system} stored its parameters", {"system": system})
        # load
        failures = []
        for name, value in entries:
            try:
                c.param_set(name, value, system=system)
            except GcsError as exc:
                failures.append(f"{name}: {exc}")
        ok_count = len(entries) - len(failures)
        if failures:
            raise GcsError(f"loaded {ok_count} of {len(entries)} parameters from {args.file}; failed: " + "; ".join(failures))
        return Result(True, f"loaded {ok_count} parameters into system {system} from {args.file}",
                      {"file": args.file, "count": ok_count})


# --- target and wind ---------------------------------------------------------------------------

def build_path(args):
    center = trajectory.parse_pair(args.center, "--center") if args.center else (0.0, 0.0)
    if args.shape == "waypoints":
        if not args.file:
            raise GcsError("target waypoints needs a FILE (QGC WPL 110 or CSV x_m,y_m)")
        return trajectory.load_waypoint_file(args.file, center=center, heading_deg=args.heading)
    return trajectory.shape_path(args.shape, args.size, center, args.heading)


def upload_target(sim: MavClient, points, speed: float) -> tuple[str, str]:
    items = trajectory.mission_items(points, speed)
    result, text = sim.upload_mission(items, system=TARGET_SYSTEM)
    if result != mavlink.MAV_MISSION_ACCEPTED:
        raise GcsError(f"target mission refused: {mission_result_name(result)}" + (f": {text}" if text else ""))
    return mission_result_name(result), text


def cmd_target(args) -> Result:
    try:
        points = build_path(args)
        trajectory.mission_items(points, args.speed)  # validate before connecting
    except trajectory.TrajectoryError as exc:
        raise GcsError(str(exc)) from None
    with _sim(args, TARGET_SYSTEM) as c:
        result, text = upload_target(c, points, args.speed)
    msg = f"target path {args.shape}: {trajectory.describe(points)} at {args.speed:g} m/s, {result}"
    if text:
        msg += f" ({text})"
    return Result(True, msg, {"shape": args.shape, "waypoints": len(points),
                              "loop_m": round(trajectory.path_length(points), 3),
                              "speed": args.speed, "result": result, "statustext": text})


def cmd_wind(args) -> Result:
    values = {"SIM_WIND_N": args.north, "SIM_WIND_E": args.east, "SIM_WIND_D": args.down}
    if args.gust is not None:
        values["SIM_GUST"] = args.gust
    for name, v in values.items():
        if not math.isfinite(v):
            raise GcsError(f"{name} must be finite, got {v}")
    with _sim(args) as c:
        got = {name: c.param_set(name, v, system=SIM_SYSTEM).value for name, v in values.items()}
    msg = f"wind N {got['SIM_WIND_N']:g} E {got['SIM_WIND_E']:g} D {got['SIM_WIND_D']:g} m/s"
    if "SIM_GUST" in got:
        msg += f", gust {got['SIM_GUST']:g} m/s RMS"
    return Result(True, msg, {"params": got})


# --- log ---------------------------------------------------------------------------------------

def cmd_log(args) -> Result:
    """Record both links into one .tlog until SIGINT/SIGTERM (or --duration)."""
    writer = TlogWriter(args.file)
    clients = []
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        clients.append(MavClient(args.vehicle_url, tlog=writer, name="vehicle"))
        clients.append(MavClient(args.sim_url, tlog=writer, name="sim"))
        if not any(c.wait_state(lambda c=c: c.heard, args.timeout) for c in clients):
            raise NoHeartbeat(f"nothing to log: no HEARTBEAT on {args.vehicle_url} or {args.sim_url} "
                              f"within {args.timeout:g} s")
        heard = sorted({s for c in clients for s in c.heard})
        if not args.json:
            print(f"logging systems {heard} to {args.file} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        while not stop["flag"] and (args.duration is None or time.monotonic() - t0 < args.duration):
            time.sleep(0.1)
    finally:
        for c in clients:
            c.close()
        writer.close()
        for s, h in old.items():
            signal.signal(s, h)
    return Result(True, f"wrote {writer.frames} frames to {args.file}", {"file": args.file, "frames": writer.frames})


class NoHeartbeat(GcsError):
    pass


# --- run / plot / report (in runner.py) -------------------------------------------------------

def cmd_run(args) -> Result:
    from .runner import run_flight
    return run_flight(args)


def cmd_sweep(args) -> Result:
    from .sweep import cmd_sweep as sweep
    return sweep(args)


def cmd_plot(args) -> Result:
    from .runner import redraw
    return redraw(args.run_dir, video=args.video)


def cmd_report(args) -> Result:
    from .runner import recompute_report
    return recompute_report(args.run_dir)


COMMANDS = {
    "status": cmd_status, "watch": cmd_watch, "arm": cmd_arm, "disarm": cmd_disarm,
    "takeoff": cmd_takeoff, "track": cmd_track, "hold": cmd_hold, "land": cmd_land,
    "mode": cmd_mode, "param": cmd_param, "target": cmd_target, "wind": cmd_wind,
    "log": cmd_log, "run": cmd_run, "plot": cmd_plot, "report": cmd_report, "sweep": cmd_sweep,
}
