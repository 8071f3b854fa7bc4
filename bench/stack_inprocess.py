"""The whole lockstep loop in ONE process, for profiling and a per-part cost split.

The real ``sitl.simulation.Simulation`` and its ``AutopilotLink``, and the real
``autopilot.app.Autopilot``, talk over real UDP sockets on 127.0.0.1 exactly as the two
programs do, but they take turns in one thread: no scheduler, no wake-ups, no other
process. What it measures is compute (and the cost of the socket calls themselves), split by
part in CPU time of the thread (so other processes sharing the cores do not inflate it); the
transport's hand-offs are what ``bench_stack.py`` adds on top.

    python bench/stack_inprocess.py [--seconds S] [--profile] [--trajectory figure8]

The flight: arm, take off to 1 m, TRACK (figure-8 at 1 m/s, wind 0.45, 0.15 m/s), as
``make demo``; commands go to the autopilot's handlers directly (no ground station).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
ROOT = Path(__file__).resolve().parent.parent
if not os.environ.get("PYTHONPATH"):
    # this tree's code; a PYTHONPATH names the tree to measure (an A/B: PYTHONPATH=/tmp/base
    # python bench/stack_inprocess.py): inserting this tree first would measure this one instead
    sys.path.insert(0, str(ROOT))

NAN = math.nan


def measured_tree() -> str:
    """The tree whose sitl and autopilot this process imports (printed first, for A/Bs)."""
    import autopilot
    import sitl

    return f"sitl {Path(sitl.__file__).resolve().parent.parent}, autopilot {Path(autopilot.__file__).resolve().parent.parent}"


from mavio.ports import free_udp_ports as _free_ports  # noqa: E402  # loopback UDP ports free now


class InProcessStack:
    """Simulation + Autopilot stepping in turn over loopback UDP."""

    def __init__(self, seed: int = 1, imu_hz: float | None = None, camera: tuple[int, int] | None = None,
                 trajectory: str = "figure8", speed: float = 1.0, wind=(0.45, 0.15), signed: bool = False,
                 evict_mb: float = 0.0):
        import dataclasses

        from autopilot.app import Autopilot
        from autopilot.params import ParamTable
        from groundstation.trajectory import shape_path
        from sitl.link import AutopilotLink
        from sitl.simulation import Simulation
        from sitl.vehicle import load_vehicle
        from sitl.world import load_world

        import cv2

        cv2.setNumThreads(1)      # as quad-sitl does
        vehicle, world = load_vehicle(), load_world()
        if imu_hz is not None:
            rates = dataclasses.replace(world.rates, imu_hz=float(imu_hz), physics_hz=max(1000.0, float(imu_hz)))
            world = dataclasses.replace(world, rates=rates)
        params = ParamTable()
        if camera is not None:
            w, h = camera
            raw = dict(vehicle.raw)
            raw["camera"] = dict(raw.get("camera", {}), width=int(w), height=int(h))
            vehicle = dataclasses.replace(vehicle, raw=raw)
            params.set("CAM_WIDTH", float(w))
            params.set("CAM_HEIGHT", float(h))
        self.sim = Simulation(vehicle, world, seed)
        self.sim.params.set("SIM_WIND_N", float(wind[0]))
        self.sim.params.set("SIM_WIND_E", float(wind[1]))
        sim_port, gcs_port = _free_ports(2)
        self.link = AutopilotLink(f"udpin:127.0.0.1:{sim_port}")
        self.ap = Autopilot(params, sim_url=f"udpout:127.0.0.1:{sim_port}",
                            gcs_urls=(f"udpin:127.0.0.1:{gcs_port}",), log=None)
        if signed:
            # every link signed, as `quad-gcs run` signs them (the flights of bench_stack.py)
            from mavio.signing import enable_signing, new_key

            key = new_key()
            enable_signing(self.link.link, key, 1)
            enable_signing(self.ap.sim.link, key, 1)
            for i, l in enumerate(self.ap.gcs_links):
                enable_signing(l, key, 2 + i)
        # --evict-mb: memory written (one store per 64-byte line) before each autopilot turn, as
        # another process's working set evicts the caches at a hand-off; outside the CPU counted
        self._evict = None
        if evict_mb > 0.0:
            import numpy as np

            self._evict = np.zeros(int(evict_mb * (1 << 20)) // 8 + 1)
        self.path = shape_path(trajectory)
        self.speed = float(speed)
        self.phase = "wait"
        self.cost = {"sim.sample": 0.0, "sim.send": 0.0, "autopilot": 0.0, "sim.recv": 0.0, "sim.advance": 0.0}
        self.ticks = 0
        self.track_start_s: float | None = None

    def _command(self, handler, params) -> None:
        from autopilot.services.commands import Command

        p = tuple(params) + (NAN,) * (7 - len(params))
        handler(Command(0, p, 255, 190))

    def _script(self) -> None:
        ap, t = self.ap, self.sim.time_s
        if self.phase == "wait" and t > 3.0:
            ap._update_health()
            if ap.prearm_ok:
                self._command(ap._cmd_arm, (1.0,))
                self._command(ap._cmd_takeoff, (NAN,) * 6 + (1.0,))
                self.phase = "takeoff"
        elif self.phase == "takeoff" and ap.estimate is not None and ap.estimate.height > 0.9 \
                and ap.commander.mode.name == "HOLD":
            self._command(ap._cmd_follow, (201.0,))
            if ap.commander.mode.name == "TRACK":
                self.sim.target.set_path(self.path)
                self.sim.params.set("SIM_TGT_SPEED", self.speed)
                self.phase = "track"
                self.track_start_s = t

    def tick(self) -> None:
        pc = time.thread_time   # CPU time of this thread: what another process takes does not count
        sim, link, ap, cost = self.sim, self.link, self.ap, self.cost
        t0 = pc()
        out = sim.sample()
        t1 = pc()
        link.send_tick(out)
        t2 = pc()
        if self._evict is not None:
            self._evict[::8] += 1.0
        t2e = pc()
        ap.step(timeout=0.05)
        t3 = pc()
        for msg in link.link.recv():
            if msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == out.time_usec:
                link.take_actuator(msg)
        t4 = pc()
        sim.advance(link.controls, link.armed)
        t5 = pc()
        cost["sim.sample"] += t1 - t0
        cost["sim.send"] += t2 - t1
        cost["autopilot"] += t3 - t2e
        cost["sim.recv"] += t4 - t3
        cost["sim.advance"] += t5 - t4
        self.ticks += 1
        if self.ticks % 25 == 0:
            self._script()

    def start(self) -> None:
        """The autopilot speaks first (its HEARTBEAT registers it as the SITL's client)."""
        self.ap.step(timeout=0.0)
        deadline = time.monotonic() + 2.0
        while not self.link.link.clients and time.monotonic() < deadline:
            self.link.link.recv(timeout=0.05)

    def fly(self, track_seconds: float) -> float:
        """Fly until ``track_seconds`` of TRACK have passed; returns the wall time of the loop."""
        self.start()
        t0 = time.perf_counter()
        limit = 40.0 + track_seconds
        while self.sim.time_s < limit:
            self.tick()
            if self.track_start_s is not None and self.sim.time_s - self.track_start_s >= track_seconds:
                break
        return time.perf_counter() - t0

    def close(self) -> None:
        self.ap.close()
        self.link.link.close()


def _split_by_kind(ap) -> dict[str, list[int]]:
    """Wraps the autopilot's sensor receive and its receive-to-send record: each sample's CPU
    time filed under what its datagram carried (the camera's, range / flow, the IMU alone)."""
    samples: dict[str, list[int]] = {"a camera frame": [], "range / flow": [], "HIL_SENSOR alone": []}
    kind = ["HIL_SENSOR alone"]
    recv = ap.sim.recv

    def recv_and_classify(**kwargs):
        msgs = recv(**kwargs)
        names = {m.get_type() for m in msgs}
        kind[0] = ("a camera frame" if "LANDING_TARGET" in names else
                   "range / flow" if names & {"HIL_OPTICAL_FLOW", "DISTANCE_SENSOR"} else "HIL_SENSOR alone")
        return msgs

    class Filed:
        """The autopilot's receive-to-send record, each sample also filed under its kind."""

        def __init__(self, record):
            self.record = record

        def add(self, ns):
            samples[kind[0]].append(ns)
            self.record.add(ns)

        def __getattr__(self, name):
            return getattr(self.record, name)

    class FiledAfter(Filed):
        """The work after the send, filed under the same sample's kind (AP8: the whole work)."""

        def add(self, ns):
            after[kind[0]].append(ns)
            self.record.add(ns)

    after: dict[str, list[int]] = {k: [] for k in samples}
    ap.sim.recv = recv_and_classify
    ap.compute_cpu = Filed(ap.compute_cpu)
    ap.after_send_cpu = FiledAfter(ap.after_send_cpu)
    samples["_after"] = after           # (printed beside each kind: its after-send and whole work)
    return samples


_PARTS = (("sim", "recv", "receive + decode"), ("gate", "imu", "input gate"),
          ("ekf", "predict_state", "predict_state"), ("ekf", "flight_estimate", "flight_estimate"),
          ("commander", "update", "commander"), ("navigator", "setpoint", "navigator"),
          ("cascade", "command", "cascade"), ("cascade", "inner_step", "cascade inner step"),
          ("sim", "send_actuators", "send"))
# the camera sample's (run whole before its send): its own parts, nested ones said so ("of it")
_CAMERA_PARTS = (("pending", "message", "LANDING_TARGET unpack"), ("gate", "target", "camera: input gate"),
                 ("ekf", "predict", "predict (state + covariance)"), ("ekf", "predict_covariance", "  of it: covariance"),
                 ("ekf", "update_target", "update_target"), ("ekf", "_fused", "  of it: _fused (line of sight)"),
                 ("ekf", "_fuse_target_course", "  of it: the course"), ("ekf", "_attitude_at", "  of it: the history"),
                 ("ap", "_fuse_camera", "_fuse_camera"), ("ap", "_decide", "commander + navigator"))


def _split_by_part(ap) -> dict[str, dict[str, list[int]]]:
    """Wraps the lone and the camera samples' parts (each call timed in thread CPU, ~0.3-0.5 us of
    timer a part included): each sample whose datagram was the HIL_SENSOR alone, or carried a
    LANDING_TARGET, files its parts' times before its send and its receive-to-send, by kind.
    Scratch-grade: the wrappers cost what they measure, so read the split."""
    from mavio import fastparse

    tt = time.thread_time_ns
    labels = {"HIL_SENSOR alone": [label for _, _, label in _PARTS],
              "a camera frame": [label for _, _, label in _PARTS + _CAMERA_PARTS]}
    parts: dict[str, dict[str, list[int]]] = {k: {label: [] for label in v} for k, v in labels.items()}
    for v in parts.values():
        v["receive-to-send"] = []
    current: dict[str, int] = {}
    kind = [None]
    sent = [False]      # after the send (the commander, navigator, outer loops in flight): not filed

    def timed(obj, name, label):
        f = getattr(obj, name)

        def call(*a, **k):
            t0 = tt()
            r = f(*a, **k)
            if label == "receive + decode":
                names = [m.get_type() for m in r]
                kind[0] = ("HIL_SENSOR alone" if names == ["HIL_SENSOR"] else
                           "a camera frame" if "LANDING_TARGET" in names else None)
                sent[0] = False
            if not sent[0]:
                current[label] = current.get(label, 0) + tt() - t0
            return r
        setattr(obj, name, call)
        return f

    owners = {"ap": ap, "pending": fastparse.Pending}
    restore = []
    for owner, name, label in _PARTS + _CAMERA_PARTS:
        obj = owners[owner] if owner in owners else getattr(ap, owner)
        if hasattr(obj, name):
            f = timed(obj, name, label)
            if isinstance(obj, type):
                restore.append((obj, name, f))

    class Parted:
        """The autopilot's receive-to-send record; a lone or camera sample's parts filed with it."""

        def __init__(self, record):
            self.record = record

        def add(self, ns):
            filed = parts.get(kind[0])
            if filed is not None:
                for label, v in current.items():
                    filed.setdefault(label, []).append(v)
                filed["receive-to-send"].append(ns)
            current.clear()
            sent[0] = True
            self.record.add(ns)

        def __getattr__(self, name):
            return getattr(self.record, name)

    ap.compute_cpu = Parted(ap.compute_cpu)
    parts["_restore"] = restore        # the class attributes wrapped (put back at the end)
    return parts


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds of TRACK")
    ap.add_argument("--profile", action="store_true", help="cProfile the loop, print the top functions")
    ap.add_argument("--signed", action="store_true", help="sign every link, as quad-gcs run does (the flights)")
    ap.add_argument("--evict-mb", type=float, default=0.0, metavar="MB",
                    help="write MB of memory before each autopilot turn (the caches another process leaves)")
    ap.add_argument("--by-kind", action="store_true",
                    help="the autopilot's receive-to-send split by what its datagram carried (wraps two calls)")
    ap.add_argument("--parts", action="store_true",
                    help="the lone HIL_SENSOR sample's and the camera sample's receive-to-send split by part "
                         "(wraps ~20 calls; the camera's nested parts said so)")
    args = ap.parse_args()
    print(f"measuring the tree of {measured_tree()}")
    stack = InProcessStack(signed=args.signed, evict_mb=args.evict_mb)
    by_kind = _split_by_kind(stack.ap) if args.by_kind else None
    by_part = _split_by_part(stack.ap) if args.parts else None
    try:
        if args.profile:
            import cProfile
            import pstats

            prof = cProfile.Profile()
            prof.enable()
            wall = stack.fly(args.seconds)
            prof.disable()
            pstats.Stats(prof).sort_stats("tottime").print_stats(40)
        else:
            wall = stack.fly(args.seconds)
        sim_s = stack.sim.time_s
        cpu = sum(stack.cost.values())
        print(f"phase {stack.phase}; {sim_s:.1f} s simulated in {wall:.2f} s wall, {cpu:.2f} s CPU: "
              f"compute-bound RTF {sim_s / cpu:.1f}x (CPU), {sim_s / wall:.1f}x (wall)")
        for name, t in stack.cost.items():
            print(f"  {name:12s} {t / sim_s * 1e3:7.1f} ms per simulated s  {t / stack.ticks * 1e6:7.1f} us/tick")
        sim = stack.sim
        print(f"  of sim.sample: camera {getattr(sim, 'camera_s', 0.0) / sim_s * 1e3:.1f} ms per simulated s "
              f"({getattr(sim, 'camera_s', 0.0) / max(sim.frame_index, 1) * 1e6:.0f} us a frame, wall clock)")
        if hasattr(stack.ap, "compute_times"):
            print(f"  autopilot per-sample compute: {stack.ap.compute_times.summary()}")
        if hasattr(stack.ap, "compute_cpu"):
            print(f"  autopilot receive-to-send in CPU time: {stack.ap.compute_cpu.summary()}")
        if getattr(getattr(stack.ap, "after_send_cpu", None), "count", 0):
            print(f"  autopilot work after the send in CPU time: {stack.ap.after_send_cpu.summary()}")
        after = (by_kind or {}).pop("_after", {})
        for kind, v in (by_kind or {}).items():
            a = after.get(kind, [])
            # each sample's whole work (receive to ready for the next): its receive-to-send + its after-send
            whole = sorted(x + y for x, y in zip(v, a)) if len(a) == len(v) else []
            v.sort()
            a.sort()
            if v:
                print(f"  receive-to-send (CPU), datagrams with {kind}: {len(v) / stack.ticks * 100:.1f} % of the "
                      f"samples, p50 {v[len(v) // 2] / 1e3:.1f} us, mean {sum(v) / len(v) / 1e3:.1f} us")
            if whole:
                print(f"    after the send p50 {a[len(a) // 2] / 1e3:.1f} / mean {sum(a) / len(a) / 1e3:.1f} us; "
                      f"the whole work p50 {whole[len(whole) // 2] / 1e3:.1f} / mean {sum(whole) / len(whole) / 1e3:.1f} us")
        restore = (by_part or {}).pop("_restore", [])
        for obj, name, f in restore:
            setattr(obj, name, f)
        for kind, filed in (by_part or {}).items():
            if not filed["receive-to-send"]:
                continue
            print(f"  the {'lone HIL_SENSOR' if kind == 'HIL_SENSOR alone' else 'camera'} sample by part before its "
                  "send (CPU, timers included; the cascade runs when flying, in flight its inner step"
                  + ("; a camera sample runs whole" if kind != "HIL_SENSOR alone" else "") + "):")
            for label, v in filed.items():
                v.sort()
                if v:
                    print(f"    {label:30s} p50 {v[len(v) // 2] / 1e3:5.1f} us, mean {sum(v) / len(v) / 1e3:5.1f} us "
                          f"({len(v)} samples)")
    finally:
        stack.close()


if __name__ == "__main__":
    main()
