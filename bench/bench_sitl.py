"""quad-sitl's cost: per simulated second (physics, sensors, camera, link) and its real-time
factor in lockstep against a do-nothing echo client in another process, with the bare
two-process pymavlink exchange (HIL_SENSOR <-> HIL_ACTUATOR_CONTROLS) as the baseline.

    python bench/bench_sitl.py [--seconds S] [--spin-us US]

Prints figures only (speed is never asserted).
"""
from __future__ import annotations

import argparse
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


from mavio.ports import free_udp_ports as free_ports  # noqa: E402  # loopback UDP ports free now


# --- helper processes ------------------------------------------------------------------------
def echo_client(port: int, seconds: float, spin: bool = False) -> None:
    """The do-nothing autopilot: heartbeat, then echo every HIL_SENSOR at once (raw socket);
    ``spin``: wait for the next sample with mavio.spin.SpinWait (1 ms cap) instead of select."""
    from pymavlink.dialects.v20 import common as mavlink

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(("127.0.0.1", port))

    class W:
        def write(self, b):
            sock.send(b)

    mav = mavlink.MAVLink(W(), srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    controls = [0.0] * 16
    mav.heartbeat_send(2, 12, 0, 0, 0)
    n = 0
    t_first = None
    last_t = 0
    end_sim = int(seconds * 1e6)
    waiter = None
    if spin:
        from mavio.spin import SpinWait

        waiter = SpinWait([sock.fileno()], max_spin_s=0.001)
    while True:
        r = waiter.wait(1.0) if waiter is not None else select.select([sock], [], [], 1.0)[0]
        if not r:
            mav.heartbeat_send(2, 12, 0, 0, 0)
            continue
        data = sock.recv(65535)
        for m in mav.parse_buffer(data) or []:
            if m.get_type() == "HIL_SENSOR":
                if t_first is None:
                    t_first = time.perf_counter()
                mav.hil_actuator_controls_send(m.time_usec, controls, 0, 1)
                n += 1
                last_t = m.time_usec
        if last_t >= end_sim:
            wall = time.perf_counter() - t_first
            print(f"{n} {last_t} {wall}", flush=True)
            return


def bare_sender(port: int, seconds: float) -> None:
    """The baseline: a minimal pymavlink sender doing the lockstep exchange with the echo client."""
    from pymavlink.dialects.v20 import common as mavlink

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    peer = None

    class W:
        def write(self, b):
            sock.sendto(b, peer)

    mav = mavlink.MAVLink(W(), srcSystem=200, srcComponent=1)
    while peer is None:
        data, peer = sock.recvfrom(65535)
    t = 0
    t0 = time.perf_counter()
    end = int(seconds * 1e6)
    while t <= end:
        mav.hil_sensor_send(t, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 0.0, 0.0, 0.0, 25.0, 0x11FF)
        got = False
        while not got:
            r, _, _ = select.select([sock], [], [], 0.05)
            if not r:
                break
            data, _ = sock.recvfrom(65535)
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t:
                    got = True
        if got:
            t += 4000
    print(f"sender {t / 1e6 / (time.perf_counter() - t0)}", flush=True)


# --- measurements ----------------------------------------------------------------------------
def in_process_costs(seconds: float) -> None:
    from mavio.link import open_link
    from sitl.dynamics import command_for_omega, hover_omega
    from sitl.link import AutopilotLink, ControlLink
    from sitl.simulation import Simulation
    from sitl.vehicle import load_vehicle
    from sitl.world import load_world

    vehicle, world = load_vehicle(), load_world()
    sim = Simulation(vehicle, world, 1)
    ap_port, ctl_port = free_ports(2)
    ap = AutopilotLink(f"udpin:127.0.0.1:{ap_port}")
    ctl = ControlLink(f"udpin:127.0.0.1:{ctl_port}", sim.params, lambda plan: None, world.origin)
    # registered peers that read nothing (the kernel drops what overflows; sending is what we time)
    peer_ap = open_link(f"udpout:127.0.0.1:{ap_port}", system=1, component=1)
    peer_gcs = open_link(f"udpout:127.0.0.1:{ctl_port}", system=255, component=190)
    peer_ap.mav.heartbeat_send(2, 12, 0, 0, 0)
    peer_gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
    time.sleep(0.05)
    ap.link.recv()
    ctl.link.recv()
    hover = command_for_omega(vehicle.airframe, hover_omega(vehicle.airframe, world.gravity))
    cmds = [hover * 1.02] * 4
    ticks = int(seconds * 250)
    t_phys = t_sample = t_link = 0.0
    pc = time.perf_counter
    for _ in range(ticks):
        t0 = pc()
        out = sim.sample()
        t1 = pc()
        ap.send_tick(out)
        ctl.send_tick(out)
        t2 = pc()
        sim.advance(cmds, True)
        t3 = pc()
        t_sample += t1 - t0
        t_link += t2 - t1
        t_phys += t3 - t2
        if _ % 100 == 0:
            peer_ap.recv()
            peer_gcs.recv()
    sim_s = ticks / 250.0
    t_cam = sim.camera_s           # the frames' render and search (Simulation's own timer)
    t_sens = t_sample - t_cam
    total = t_phys + t_sample + t_link
    print(f"in-process, {sim_s:g} s simulated ({sim.substeps} physics steps per IMU tick, "
          f"{sim.frame_index} frames):")
    for name, t in (("physics (dynamics+wind+battery+target)", t_phys), ("sensors (IMU, mag, flow, range)", t_sens),
                    ("camera (render+extract+fields)", t_cam), ("link (encode+send, both links)", t_link)):
        print(f"  {name:42s} {t / sim_s * 1e3:8.1f} ms per simulated s  ({t / ticks * 1e6:6.1f} us/tick, "
              f"{100 * t / total:4.1f} %)")
    print(f"  {'total':42s} {total / sim_s * 1e3:8.1f} ms per simulated s  -> compute-bound RTF {sim_s / total:.1f}x")
    for link in (ap.link, ctl.link, peer_ap, peer_gcs):
        link.close()


def lockstep_rtf(seconds: float, spin_us: float, echo_spin: bool = False) -> float:
    ap_port, ctl_port = free_ports(2)
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.app", "--autopilot", f"udpin:127.0.0.1:{ap_port}",
                             "--control", f"udpin:127.0.0.1:{ctl_port}", "--spin-us", str(spin_us)],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        line = sitl.stderr.readline()
        if "quad-sitl:" not in line:
            raise RuntimeError(f"quad-sitl did not start: {line}")
        echo = subprocess.run([sys.executable, __file__, "--echo", str(ap_port), "--seconds", str(seconds)]
                              + (["--echo-spin"] if echo_spin else []),
                              cwd=ROOT, capture_output=True, text=True, timeout=600)
        n, last, wall = echo.stdout.split()
        return int(last) / 1e6 / float(wall)
    finally:
        sitl.terminate()
        sitl.wait(5)


def baseline_rtf(seconds: float) -> float:
    (port,) = free_ports(1)
    sender = subprocess.Popen([sys.executable, __file__, "--sender", str(port), "--seconds", str(seconds)],
                              cwd=ROOT, stdout=subprocess.PIPE, text=True)
    time.sleep(0.3)
    echo = subprocess.run([sys.executable, __file__, "--echo", str(port), "--seconds", str(seconds)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    sender.wait(30)
    n, last, wall = echo.stdout.split()
    return int(last) / 1e6 / float(wall)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--spin-us", type=float, nargs="*", default=[0.0, 100.0])
    ap.add_argument("--echo", type=int)
    ap.add_argument("--sender", type=int)
    ap.add_argument("--echo-spin", action="store_true", help="the echo client spins (mavio.spin) too")
    ap.add_argument("--no-inprocess", action="store_true")
    args = ap.parse_args()
    if args.echo:
        echo_client(args.echo, args.seconds, args.echo_spin)
        return
    if args.sender:
        bare_sender(args.sender, args.seconds)
        return
    if not args.no_inprocess:
        in_process_costs(args.seconds)
    base = baseline_rtf(args.seconds)
    print(f"baseline: bare pymavlink sender <-> echo client (two processes, UDP loopback): {base:.1f}x real time")
    for spin in args.spin_us:
        rtf = lockstep_rtf(args.seconds, spin, args.echo_spin)
        print(f"quad-sitl lockstep (--spin-us {spin:g}) <-> echo client{' (spinning)' if args.echo_spin else ''}: "
              f"{rtf:.1f}x real time, {rtf / base:.2f} of the baseline")


if __name__ == "__main__":
    main()
