"""The hardware path against the SITL profile, the same flight on both (figures, never assertions).

    python bench/bench_hardware.py [--speed 2] [--track-s 20] [--heading 20] [--link udp|pty] [--flavour px4]

Baseline: quad-sitl (free-running at --speed) + quad-autopilot --profile sitl, motors from our
mixer (HIL_ACTUATOR_CONTROLS).  Hardware: quad-sitl --board (the same speed, its heading
--heading degrees off) + quad-autopilot --profile hardware, SET_ATTITUDE_TARGET to the board
over UDP or a pseudo-terminal pair, the camera's LANDING_TARGET as quad-camera would send it.
The flight: take-off to 1 m, 3 s hold over the still target, then TRACK of the target on a
1 m-radius circle at 0.5 m/s for --track-s simulated seconds (the first 3 s not counted).
Printed per run, from ground truth (the SITL's control link): take-off overshoot, hold height
error and drift, tracking RMS and max, the autopilot's per-sample compute (its exit line); then
the ratios hardware / baseline.  Free-running real-time control is sensitive to a starved CPU
(a companion computer that falls behind flies late setpoints): the load average is printed
before and after; compare runs at similar load.
"""
from __future__ import annotations

import argparse
import errno
import math
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mavio.link import mavlink, open_link  # noqa: E402

BIN = Path(sys.executable).parent
AP, SIM, TARGET = 1, 200, 201
HOLD, TRACK = 50593792, 134479872


from mavio.ports import free_udp_ports as free_ports  # noqa: E402  # loopback UDP ports free now


class Client:
    def __init__(self, url):
        self.link = open_link(url, system=255, component=190)
        self.latest = {}
        self.acks = []
        self.texts = []
        self._hb = 0.0

    def pump(self, d=0.0):
        end = time.monotonic() + d
        while True:
            now = time.monotonic()
            if now >= self._hb:
                self._hb = now + 0.5
                self.link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            for m in self.link.recv(0.005):
                self.latest[(m.get_srcSystem(), m.get_type())] = m
                if m.get_type() == "COMMAND_ACK":
                    self.acks.append(m)
                elif m.get_type() == "STATUSTEXT":
                    self.texts.append(m.text)
            if time.monotonic() >= end:
                return

    def msg(self, sysid, kind):
        return self.latest.get((sysid, kind))

    def command(self, cmd, *p, timeout=5.0):
        p = list(p) + [0.0] * (7 - len(p))
        self.pump(0.2)                          # drain what queued while we were not reading
        mark = len(self.acks)
        self.link.mav.command_long_send(AP, 1, cmd, 0, *p)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.01)
            for a in self.acks[mark:]:
                if a.command == cmd:
                    return a.result
        return None


class PtyCable:
    def __init__(self):
        self.ma, self.sa = os.openpty()
        self.mb, self.sb = os.openpty()
        for fd in (self.sa, self.sb):
            tty.setraw(fd)
        for fd in (self.ma, self.mb):
            os.set_blocking(fd, False)
        self.a, self.b = os.ttyname(self.sa), os.ttyname(self.sb)
        self.stop = False
        threading.Thread(target=self.run, daemon=True).start()

    def run(self):
        while not self.stop:
            r, _, _ = select.select([self.ma, self.mb], [], [], 0.05)
            for src, dst in ((self.ma, self.mb), (self.mb, self.ma)):
                if src in r:
                    try:
                        os.write(dst, os.read(src, 65536))
                    except OSError as exc:
                        if exc.errno not in (errno.EAGAIN, errno.EIO):
                            raise


def upload_circle(sim: Client, radius=1.0, speed=0.5):
    n = int(math.ceil(2 * math.pi * radius / 0.05))
    pts = [(radius - radius * math.cos(2 * math.pi * i / n), radius * math.sin(2 * math.pi * i / n)) for i in range(n)]
    M = mavlink
    items = [(M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_FRAME_MISSION, 1.0, speed, 0, 0)]
    items += [(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_LOCAL_NED, 0, 0, int(round(x * 1e4)), int(round(y * 1e4))) for x, y in pts]
    items.append((M.MAV_CMD_DO_JUMP, M.MAV_FRAME_MISSION, 1.0, -1.0, 0, 0))
    sim.link.mav.mission_count_send(TARGET, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    end = time.monotonic() + 15
    while time.monotonic() < end:
        for m in sim.link.recv(0.01):
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.get_srcSystem() == TARGET:
                c, f, p1, p2, x, y = items[m.seq]
                sim.link.mav.mission_item_int_send(TARGET, 1, m.seq, f, c, 0, 1, p1, p2, 0, 0, x, y, 0,
                                                   M.MAV_MISSION_TYPE_MISSION)
            elif m.get_type() == "MISSION_ACK" and m.get_srcSystem() == TARGET:
                return
            sim.latest[(m.get_srcSystem(), m.get_type())] = m
    raise RuntimeError("mission upload timed out")


def fly(hardware: bool, args) -> dict:
    sim_port, ctl_port, gcs_port = free_ports(3)
    cable = PtyCable() if hardware and args.link == "pty" else None
    if hardware:
        board_url = f"{cable.a},921600" if cable else f"udpin:127.0.0.1:{sim_port}"
        ap_url = f"serial:{cable.b}:921600" if cable else f"udpout:127.0.0.1:{sim_port}"
        sitl_cmd = [BIN / "quad-sitl", "--board", args.flavour, "--board-heading", str(args.heading),
                    "--camera-out", f"udpout:127.0.0.1:{gcs_port}"]
        ap_cmd = [BIN / "quad-autopilot", "--profile", "hardware"]
    else:
        board_url, ap_url = f"udpin:127.0.0.1:{sim_port}", f"udpout:127.0.0.1:{sim_port}"
        sitl_cmd, ap_cmd = [BIN / "quad-sitl"], [BIN / "quad-autopilot"]
    logs = {}
    procs = []
    for name, cmd in (("sitl", sitl_cmd + ["--speed", str(args.speed), "--autopilot", board_url, "--control",
                                           f"udpin:127.0.0.1:{ctl_port}"]),
                      ("autopilot", ap_cmd + ["--sim", ap_url, "--gcs", f"udpin:127.0.0.1:{gcs_port}"])):
        logs[name] = open(f"/tmp/bench_hardware_{name}_{os.getpid()}.log", "w+")
        procs.append(subprocess.Popen([str(c) for c in cmd], stdout=logs[name], stderr=subprocess.STDOUT))
    gcs, sim = Client(f"udpout:127.0.0.1:{gcs_port}"), Client(f"udpout:127.0.0.1:{ctl_port}")
    out = {}
    try:
        def wait(pred, timeout, what):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                gcs.pump(0.01)
                sim.pump(0.0)
                if pred():
                    return
            raise RuntimeError(f"timed out waiting for {what}: {gcs.texts[-5:]}")

        def truth():
            return sim.msg(SIM, "LOCAL_POSITION_NED")

        def sim_t():
            t = truth()
            return -1.0 if t is None else t.time_boot_ms * 1e-3

        def run_for(seconds, sample):
            t_end = sim_t() + seconds
            last = None
            while sim_t() < t_end:
                gcs.pump(0.005)
                sim.pump(0.0)
                v = truth()
                if v is not None and v is not last:
                    last = v
                    sample(v)

        def prearm():
            st = gcs.msg(AP, "SYS_STATUS")
            return st is not None and st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        wait(prearm, 60, "pre-arm")
        wall0 = time.monotonic()
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == 0
        assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == 0
        heights = []
        wait(lambda: (gcs.msg(AP, "HEARTBEAT") is not None and gcs.msg(AP, "HEARTBEAT").custom_mode == HOLD), 60,
             "HOLD")
        hold = []
        run_for(3.0, lambda v: hold.append((-v.z, v.x, v.y)))
        heights = [h for h, _, _ in hold]
        out["hold_height_err_max_m"] = max(abs(h - 1.0) for h in heights)
        out["hold_drift_m"] = max(math.hypot(x - hold[0][1], y - hold[0][2]) for _, x, y in hold)
        upload_circle(sim)
        assert gcs.command(mavlink.MAV_CMD_DO_FOLLOW, 201.0) == 0
        run_for(3.0, lambda v: None)
        errs = []

        def track(v):
            tg = sim.msg(TARGET, "LOCAL_POSITION_NED")
            if tg is not None:
                errs.append(math.hypot(v.x - tg.x, v.y - tg.y))
        run_for(args.track_s - 3.0, track)
        out["track_rms_m"] = math.sqrt(sum(e * e for e in errs) / len(errs))
        out["track_max_m"] = max(errs)
        out["track_mode_kept"] = gcs.msg(AP, "HEARTBEAT").custom_mode == TRACK
        out["wall_s"] = time.monotonic() - wall0
    finally:
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
        gcs.link.close()
        sim.link.close()
        if cable:
            cable.stop = True
    logs["autopilot"].seek(0)
    m = re.search(r"per-sample compute .*?p50 (\d+) us, p99 (\d+) us", logs["autopilot"].read())
    if m:
        out["ap_p50_us"], out["ap_p99_us"] = int(m.group(1)), int(m.group(2))
    for f in logs.values():
        f.close()
        os.unlink(f.name)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=2.0)
    ap.add_argument("--track-s", type=float, default=20.0)
    ap.add_argument("--heading", type=float, default=20.0)
    ap.add_argument("--link", choices=("udp", "pty"), default="udp")
    ap.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    base = fly(False, args)
    hw = fly(True, args)
    print(f"{'':34s} {'sitl profile (baseline)':>24s} {'hardware (' + args.flavour + ', ' + args.link + ')':>24s}  ratio")
    for key in ("hold_height_err_max_m", "hold_drift_m", "track_rms_m", "track_max_m", "ap_p50_us", "ap_p99_us",
                "wall_s"):
        b, h = base.get(key, math.nan), hw.get(key, math.nan)
        ratio = h / b if b else math.nan
        print(f"{key:34s} {b:24.3f} {h:24.3f}  {ratio:5.2f}")
    print(f"TRACK kept: baseline {base.get('track_mode_kept')}, hardware {hw.get('track_mode_kept')}; "
          f"free-running at {args.speed:g}x, board heading offset {args.heading:g} deg, "
          f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
