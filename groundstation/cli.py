"""quad-gcs: the operator's command line (argparse, output formatting, exit codes).

Exit codes: 0 done, 1 the operation failed (no vehicle, denied, refused, timeout), 2 bad
arguments, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from .client import GcsError, MODES
from . import trajectory

DEFAULT_VEHICLE_URL = "udpout:127.0.0.1:14580"
DEFAULT_SIM_URL = "udpout:127.0.0.1:14560"


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite: {text!r}")
    return value


def _positive(text: str) -> float:
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return value


def _nonneg(text: str) -> float:
    value = _float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0: {text!r}")
    return value


def _pair(text: str) -> tuple[float, float]:
    try:
        return trajectory.parse_pair(text, "value")
    except trajectory.TrajectoryError:
        raise argparse.ArgumentTypeError(f"expected two numbers N,E, got {text!r}") from None


def _name_value(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name or len(name) > 16:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE (a parameter name of at most 16 characters), got {text!r}")
    return name, _float(value.strip())


def _cpu_choice(text: str) -> str:
    import os

    if text in ("auto", "off"):
        return text
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if not text.isdigit() or (allowed and int(text) not in allowed):
        raise argparse.ArgumentTypeError(f"--cpu: expected auto, off or one of the CPUs {allowed}, got {text!r}")
    return text


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quad-gcs", description="Ground station for quadtrack (MAVLink).")
    p.add_argument("--vehicle-url", default=DEFAULT_VEHICLE_URL,
                   help=f"autopilot GCS link (default {DEFAULT_VEHICLE_URL})")
    p.add_argument("--sim-url", default=DEFAULT_SIM_URL,
                   help=f"SITL simulation-control link (default {DEFAULT_SIM_URL})")
    p.add_argument("--timeout", type=_positive, default=3.0,
                   help="seconds to wait for a HEARTBEAT before giving up (default 3)")
    p.add_argument("--json", action="store_true", help="machine-readable output (one JSON object)")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="sign our links with this MAVLink 2 key and refuse unsigned, wrongly signed and replayed "
                        "frames (quad-gcs signing setup; docs/reliability.md)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sub.add_parser("status", help="one line: mode, armed, position, attitude, target, link")
    w = sub.add_parser("watch", help="live status, refreshing in place, with STATUSTEXTs (Ctrl-C ends)")
    w.add_argument("--interval", type=_positive, default=0.5)
    w.add_argument("--duration", type=_positive, default=None, help="stop after this many seconds")

    for name, what in (("arm", "arm the motors"), ("disarm", "disarm the motors")):
        a = sub.add_parser(name, help=what)
        a.add_argument("--force", action="store_true", help="param2 = 21196 (skip checks)")
    t = sub.add_parser("takeoff", help="NAV_TAKEOFF to ALT m (default: the autopilot's TKO_HEIGHT)")
    t.add_argument("altitude", nargs="?", type=_positive, default=None, metavar="ALT")
    t.add_argument("--no-wait", action="store_true", help="return after the COMMAND_ACK")
    t.add_argument("--wait-timeout", type=_positive, default=30.0)
    sub.add_parser("track", help="DO_FOLLOW the ground target (system 201): mode TRACK")
    sub.add_parser("hold", help="NAV_LOITER_UNLIM: mode HOLD")
    ld = sub.add_parser("land", help="NAV_LAND and wait for the disarm")
    ld.add_argument("--no-wait", action="store_true")
    ld.add_argument("--wait-timeout", type=_positive, default=60.0)
    m = sub.add_parser("mode", help="DO_SET_MODE by name")
    m.add_argument("name", metavar="NAME", help=" | ".join(MODES))

    pr = sub.add_parser("param", help="parameters of the autopilot (or the SITL with --sim)")
    pr.add_argument("--sim", action="store_true", help="talk to the SITL's SIM_* parameters (system 200)")
    psub = pr.add_subparsers(dest="action", required=True, metavar="ACTION")
    psub.add_parser("list")
    g = psub.add_parser("get")
    g.add_argument("name", metavar="NAME")
    s = psub.add_parser("set")
    s.add_argument("name", metavar="NAME")
    s.add_argument("value", type=_float, metavar="VALUE")
    sv = psub.add_parser("save", help="with FILE: write NAME VALUE lines; without: PREFLIGHT_STORAGE onboard")
    sv.add_argument("file", nargs="?", metavar="FILE")
    lo = psub.add_parser("load", help="set every NAME VALUE of FILE")
    lo.add_argument("file", metavar="FILE")
    for q in psub.choices.values():  # accept --sim after the action too
        q.add_argument("--sim", action="store_true", default=argparse.SUPPRESS)

    tg = sub.add_parser("target", help="upload the ground target's trajectory to the SITL")
    tg.add_argument("shape", choices=list(trajectory.SHAPES) + ["waypoints"])
    tg.add_argument("file", nargs="?", metavar="FILE", help="waypoint file (QGC WPL 110 or CSV x_m,y_m)")
    tg.add_argument("--speed", type=_nonneg, required=True, help="m/s (0 holds the target still)")
    tg.add_argument("--size", type=_positive, default=None,
                    help="circle radius 1.0, figure8 lobe radius 0.8, square side 2.0, line length 3.0 (m)")
    tg.add_argument("--center", default=None, metavar="N,E", help="metres (default 0,0)")
    tg.add_argument("--heading", type=_float, default=0.0, metavar="DEG", help="main axis, degrees from north")

    wd = sub.add_parser("wind", help="set the SITL's wind (SIM_WIND_N/E/D, SIM_GUST)")
    wd.add_argument("north", type=_float, metavar="N")
    wd.add_argument("east", type=_float, metavar="E")
    wd.add_argument("down", type=_float, nargs="?", default=0.0, metavar="D")
    wd.add_argument("--gust", type=_nonneg, default=None, metavar="G", help="turbulence RMS m/s")

    lg = sub.add_parser("log", help="record both links to FILE (.tlog) until Ctrl-C")
    lg.add_argument("file", metavar="FILE")
    lg.add_argument("--duration", type=_positive, default=None)

    r = sub.add_parser("run", help="scripted tracking flight: starts quad-sitl and quad-autopilot")
    r.add_argument("--trajectory", choices=list(trajectory.SHAPES), default="figure8")
    r.add_argument("--speed", type=_nonneg, default=1.0, help="target speed m/s")
    r.add_argument("--size", type=_positive, default=None)
    r.add_argument("--wind", type=_pair, default=(0.0, 0.0), metavar="N,E")
    r.add_argument("--gust", type=_nonneg, default=0.0)
    r.add_argument("--altitude", type=_positive, default=1.0)
    r.add_argument("--duration", type=_positive, default=60.0, help="simulated seconds in TRACK")
    r.add_argument("--seed", type=int, default=1)
    r.add_argument("--frenet", choices=["on", "off"], default="on")
    r.add_argument("--center", type=_pair, default=(0.0, 0.0), metavar="N,E",
                   help="centre of the target's path, metres (default 0,0; the target waits at the origin)")
    r.add_argument("--target-accel", type=_nonneg, default=0.0, metavar="A",
                   help="the target speeds up at A m/s^2 after TRACK (default 0: at once)")
    r.add_argument("--param", type=_name_value, action="append", default=[], metavar="NAME=VALUE",
                   help="set an autopilot parameter before take-off (repeatable); a refused value fails the run")
    r.add_argument("--sim-param", type=_name_value, action="append", default=[], metavar="NAME=VALUE",
                   help="set a SITL parameter before take-off (repeatable), e.g. SIM_SERVO_DELAY=0.004 (the "
                        "actuator latency); a refused value fails the run")
    r.add_argument("--realtime", action="store_true", help="quad-sitl --speed 1 instead of lockstep")
    r.add_argument("--cpu", type=_cpu_choice, default="off", metavar="auto|off|N",
                   help="lockstep: pin quad-sitl and quad-autopilot to one CPU (auto: a free one, parallel runs "
                        "take different ones; N: that CPU; default off, the scheduler's choice: measured faster "
                        "on a shared machine, docs/performance.md)")
    r.add_argument("--no-signing", action="store_true",
                   help="do not sign the links between the processes of the run (signed by default: a fresh key "
                        "per run, or the --signing-key given before the command)")
    r.add_argument("--out", default=None, metavar="DIR", help="run directory (default runs/<timestamp>)")
    r.add_argument("--video", action="store_true", help="save camera frames and write video.mp4")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--no-progress", action="store_true")

    sw = sub.add_parser("sweep", help="many scripted flights (every combination), locally or on a Dask cluster")
    sw.add_argument("--trajectories", default="figure8", metavar="LIST", help="e.g. circle,figure8")
    sw.add_argument("--speeds", default="1.0", metavar="LIST", help="target speeds m/s, e.g. 0.5,1.0,2.0")
    sw.add_argument("--wind", default="0", metavar="LIST", help="wind speeds m/s, e.g. 0,0.55")
    sw.add_argument("--wind-dir", type=_float, default=45.0, metavar="DEG",
                    help="the wind blows toward DEG, degrees from north (default 45)")
    sw.add_argument("--frenet", default="on,off", metavar="LIST", help="on, off or on,off (default)")
    sw.add_argument("--seeds", default="1", metavar="N|LIST", help="N: seeds 1..N; or a list 3,7")
    sw.add_argument("--duration", type=_positive, default=40.0, help="simulated seconds in TRACK per flight")
    sw.add_argument("--gust", type=_nonneg, default=0.0, help="turbulence RMS m/s of every flight")
    sw.add_argument("--altitude", type=_positive, default=1.0)
    sw.add_argument("--size", type=_positive, default=None, help="path size (default: each shape's)")
    sw.add_argument("--target-accel", type=_nonneg, default=1.0, metavar="A",
                    help="the target speeds up at A m/s^2 (default 1; 0: a step to full speed)")
    sw.add_argument("--param", type=_name_value, action="append", default=[], metavar="NAME=VALUE",
                    help="autopilot parameter of every flight (repeatable)")
    sw.add_argument("--out", required=True, metavar="DIR", help="results.csv, summary.json, plots, flights/")
    sw.add_argument("--workers", type=int, default=None, metavar="N", help="local flights at a time (default: cores)")
    sw.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                    help="run the flights on this Dask distributed scheduler (quadtrack[cluster])")
    sw.add_argument("--retry-failed", action="store_true",
                    help="fly the flights whose row in DIR/results.csv failed again (default: skip every flight with a row)")
    sw.add_argument("--no-plots", action="store_true")
    sw.add_argument("--no-progress", action="store_true")

    pl = sub.add_parser("plot", help="redraw the plots of RUN_DIR from its tlogs")
    pl.add_argument("run_dir", metavar="RUN_DIR")
    pl.add_argument("--video", action="store_true")
    rp = sub.add_parser("report", help="recompute RUN_DIR/report.json from its tlogs")
    rp.add_argument("run_dir", metavar="RUN_DIR")
    from .signing import add_parser as add_signing_parser

    add_signing_parser(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "sim", None) is None:
        args.sim = False
    from .commands import COMMANDS

    if args.signing_key and args.command != "signing":
        from mavio.signing import KeyFileError, load_key

        from . import client

        try:
            client.DEFAULT_SIGNING_KEY = load_key(
                args.signing_key, warn=lambda t: print(f"quad-gcs: warning: {t}", file=sys.stderr))
        except KeyFileError as exc:
            print(f"quad-gcs: {exc}", file=sys.stderr)
            return 2
    if args.command == "signing":
        from .signing import cmd_signing as handler
    else:
        handler = COMMANDS[args.command]
    try:
        result = handler(args)
    except KeyboardInterrupt:
        _emit(args, False, "interrupted", {})
        return 130
    except GcsError as exc:
        _emit(args, False, str(exc), {})
        return 1
    _emit(args, result.ok, result.message, result.data)
    return 0 if result.ok else int(result.data.get("exit_code", 1))


def _emit(args, ok: bool, message: str, data: dict) -> None:
    if args.json:
        payload = {"ok": ok, "command": args.command, "message": message}
        payload.update({k: v for k, v in data.items() if k not in ("quiet", "exit_code")})
        print(json.dumps(payload, default=str), flush=True)
        return
    if data.get("quiet") and ok:
        return
    stream = sys.stdout if ok else sys.stderr
    print(message if ok else f"quad-gcs {args.command}: {message}", file=stream, flush=True)


if __name__ == "__main__":
    sys.exit(main())
