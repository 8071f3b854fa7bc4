"""quad-sitl's lockstep tick alone, the compiled tick against the Python models, in one process.

The real ``Simulation`` and ``AutopilotLink`` (signed, on 127.0.0.1), and a peer socket in the
same process playing the autopilot: it sends each sample's echo (pre-encoded, signed
HIL_ACTUATOR_CONTROLS with commands around the hover), and the tick is timed from the echo's
read to the next HIL_SENSOR out, as quad-sitl's "critical path" is (receive and decode the
echo, physics, battery, target, sensors, pack, sign, send). Two set-ups alternate in the same
minutes:

* ``models``: the Python models (``Simulation.compiled_tick = False``) and the echo decoded
  into pymavlink's message (no record, no lone-datagram path): the tick before this wave;
* ``compiled``: ``sitl.tick`` (physics + battery in one numba call, IMU + magnetometer in
  another), the echo read straight from its bytes (``mavio.fastparse.ActuatorFrame``), and the
  ground stations' truth built after the send (``Simulation.truth_after_send``).

The camera is stopped (its frame is another engineer's), flow, rangefinder, battery and truth
are due as in a flight. ``--evict-mb`` writes that much memory between ticks (what the
autopilot's turn leaves in the caches). Prints figures only.

    python bench/bench_tick.py [--ticks 5000] [--rounds 3] [--evict-mb 1]
"""
from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import time
import types
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _setup(compiled: bool, key):
    from mavio import fastparse
    from mavio.link import mavlink
    from mavio.ports import free_udp_ports
    from mavio.signing import enable_signing
    from sitl.dynamics import command_for_omega, hover_omega
    from sitl.link import AutopilotLink
    from sitl.simulation import Simulation
    from sitl.vehicle import load_vehicle
    from sitl.world import load_world

    vehicle = load_vehicle()
    sim = Simulation(vehicle, load_world(), seed=5)
    sim.compiled_tick = compiled
    sim.truth_after_send = compiled      # the ground stations' truth after the send (quad-sitl's lockstep)
    sim.warm()
    sim.params.set("SIM_CAM_FAIL", 1.0)
    sim.params.set("SIM_GUST", 0.3)
    sim.params.set("SIM_WIND_N", 0.45)
    port, = free_udp_ports(1)
    link = AutopilotLink(f"udpin:127.0.0.1:{port}")
    if not compiled:       # the echo as pymavlink's message, every datagram through the framing loop
        echo = mavlink.MAVLink_hil_actuator_controls_message
        fastparse.install(link.mav, echo)
        link.link.lone_decoder = None
    enable_signing(link.link, key, 1)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.connect(("127.0.0.1", port))
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    enable_signing(types.SimpleNamespace(mav=enc), key, 2)
    hover = command_for_omega(vehicle.airframe, hover_omega(vehicle.airframe))
    peer.send(enc.heartbeat_encode(2, 12, 0, 0, 4).pack(enc))
    deadline = time.monotonic() + 2.0
    while not link.link.clients and time.monotonic() < deadline:
        link.link.recv(timeout=0.05)
    return sim, link, peer, enc, hover


def run(compiled: bool, ticks: int, evict_mb: float, key) -> dict:
    import math

    import numpy as np

    sim, link, peer, enc, hover = _setup(compiled, key)
    evict = np.zeros(int(evict_mb * (1 << 20) / 8)) if evict_mb > 0 else None
    pc, tc = time.perf_counter_ns, time.thread_time_ns
    wall, cpu = [], []
    # climb to 1 m and hold it (a PD on the true height: the same commands in both set-ups), with
    # a wobble on each motor
    out = sim.sample()
    link.send_tick(out)
    dyn = sim.dynamics
    for k in range(ticks + 250):
        c = hover * min(1.3, max(0.7, 1.0 + 0.3 * (1.0 - dyn.height) + 0.3 * dyn.velocity[2]))
        cmds = [c * (1.0 + 0.02 * math.sin(0.37 * k + i)) for i in range(4)] + [0.0] * 12
        peer.send(enc.hil_actuator_controls_encode(out.time_usec, cmds, 129, 1).pack(enc))
        try:                             # the samples the peer got (it does not read them)
            while True:
                peer.recv(4096, socket.MSG_DONTWAIT)
        except BlockingIOError:
            pass
        sim.prepare()                    # the next period's wind, off the critical path (as quad-sitl)
        if evict is not None:
            evict[::8] += 1.0            # the autopilot's turn in between
        link.link.wait(0.05)
        t0, c0 = pc(), tc()
        got = False
        for msg in link.link.recv():
            if msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == out.time_usec:
                link.take_actuator(msg)
                got = True
        sim.advance(link.controls, link.armed)
        out = sim.sample()
        link.send_tick(out)
        t1, c1 = pc(), tc()
        sim.complete_truth()             # after the send, as quad-sitl's loop does
        if not got:
            raise RuntimeError("the echo did not arrive")
        if k >= 250:
            wall.append((t1 - t0) / 1e3)
            cpu.append((c1 - c0) / 1e3)
    height = sim.dynamics.height
    link.link.close()
    peer.close()
    wall.sort()
    cpu.sort()
    return {"p50": wall[len(wall) // 2], "mean": statistics.fmean(wall), "cpu_p50": cpu[len(cpu) // 2],
            "cpu_mean": statistics.fmean(cpu), "height": height}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--evict-mb", type=float, default=1.0)
    args = ap.parse_args()
    from mavio.signing import new_key

    key = new_key()
    res: dict[str, list[dict]] = {"models": [], "compiled": []}
    print(f"load {open('/proc/loadavg').read().split()[0]}; {args.ticks} ticks a run, evict {args.evict_mb:g} MB "
          f"between ticks, signed")
    for r in range(args.rounds):
        for name in res:
            f = run(name == "compiled", args.ticks, args.evict_mb, key)
            res[name].append(f)
            print(f"  round {r + 1} {name:9s} echo read -> HIL_SENSOR sent: p50 {f['p50']:6.1f} us, mean "
                  f"{f['mean']:6.1f} us; CPU p50 {f['cpu_p50']:6.1f}, mean {f['cpu_mean']:6.1f} us "
                  f"(height {f['height']:.2f} m)", flush=True)
    med = {n: statistics.median(x["p50"] for x in v) for n, v in res.items()}
    mean = {n: statistics.median(x["mean"] for x in v) for n, v in res.items()}
    print(f"median p50: models {med['models']:.1f} us -> compiled {med['compiled']:.1f} us "
          f"(ratio {med['compiled'] / med['models']:.2f}); median mean {mean['models']:.1f} -> "
          f"{mean['compiled']:.1f} us (ratio {mean['compiled'] / mean['models']:.2f}); "
          f"load {open('/proc/loadavg').read().split()[0]}")


if __name__ == "__main__":
    main()
