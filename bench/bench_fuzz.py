"""The long fuzz run: at least 1,000,000 hostile frames (tests/reliability/fuzzer.py) on every UDP
port of quad-sitl, quad-autopilot and the quad-proxy between them, while the vehicle hovers at
real time; the same hover without the fuzzer first, in the same invocation, as the baseline.

    python bench/bench_fuzz.py [--frames 1000000] [--rate 10000] [--baseline-s 20] [--seed 1]

Prints, for the baseline and the fuzzed phase: the control loop's rate (HIL_ACTUATOR_CONTROLS
per simulated second, counted by the proxy), the simulated / wall time, the worst distance of
the vehicle from its hold point (SITL truth), heartbeats heard; then the fuzzer's mix and the
rejected-input counters of both programs, and whether every process is still alive. Figures
only: nothing is asserted (tests/reliability/test_realtime_faults.py holds the bounded test).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MAVLINK20", "1")

from tests.integration.conftest import Proc  # noqa: E402
from tests.integration.flight_helpers import AP, HOLD, SIM  # noqa: E402
from tests.reliability.fuzzer import udp_ports_of  # noqa: E402
from mavio.proxy import Faults  # noqa: E402
from tests.reliability.stack import Stack  # noqa: E402


class Starter:
    """``start_process`` for a script: logs in a folder, every process ended by PID at the end."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: list[Proc] = []

    def __call__(self, cmd, *, name=None, env=None, cwd=None) -> Proc:
        cmd = [str(c) for c in cmd]
        label = name or Path(cmd[0]).name
        out, err = self.log_dir / f"{label}.{len(self.procs)}.out", self.log_dir / f"{label}.{len(self.procs)}.err"
        with open(out, "wb") as o, open(err, "wb") as e:
            p = subprocess.Popen(cmd, stdout=o, stderr=e, stdin=subprocess.DEVNULL,
                                 env=dict(os.environ, PYTHONUNBUFFERED="1", **(env or {})), cwd=cwd)
        proc = Proc(label, cmd, p, out, err)
        self.procs.append(proc)
        return proc

    def stop_all(self) -> None:
        for p in self.procs:
            p.kill()


def counters(station, system) -> dict:
    try:
        return station.counters(system, "rx_foreign", tries=3, timeout=1.0)
    except AssertionError:
        return {}          # printed as such: the run's other figures are not lost to a lost reply


def phase(s: Stack, hold, seconds: float | None, fuzz_cmd: list[str] | None) -> dict:
    """Hover for ``seconds`` (or while the fuzzer runs); the phase's figures."""
    before = s.sim_proxy.stats()
    since = time.monotonic()
    report = None
    if fuzz_cmd is None:
        s.pump(seconds)
    else:
        # niced: on this shared 2-core machine the attacker's CPU must not be the vehicle's (a real
        # one is elsewhere); what receiving the frames costs the programs is all still here
        fz = subprocess.Popen(fuzz_cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT, preexec_fn=lambda: os.nice(19))
        while fz.poll() is None:
            s.pump(0.5)
            # keep the ground station's log short on a long run: the figures need truth only
            s.gcs.log = [e for e in s.gcs.log if e[0] >= since and e[1].get_type() == "HEARTBEAT"]
        report = json.loads(fz.stdout.read().strip().splitlines()[-1])
    wall = time.monotonic() - since
    s.pump(0.3)
    after = s.sim_proxy.stats()
    acts = (after["up"]["sources"]["HIL_ACTUATOR_CONTROLS/1"]      # the autopilot's, not a stranger's
            - before["up"]["sources"]["HIL_ACTUATOR_CONTROLS/1"])
    sim_s = (after["down"]["types"]["HIL_SENSOR"]["time_usec"] - before["down"]["types"]["HIL_SENSOR"]["time_usec"]) * 1e-6
    truth = s.sim.messages("LOCAL_POSITION_NED", SIM, since)
    worst = max(math.dist(hold, (m.x, m.y, m.z)) for m in truth) if truth else math.nan
    s.sim.log = [e for e in s.sim.log if e[0] >= time.monotonic() - 2.0]
    return {"wall_s": wall, "sim_s": sim_s, "loop_hz": acts / sim_s if sim_s > 0 else 0.0, "worst_m": worst,
            "heartbeats": len(s.gcs.messages("HEARTBEAT", AP, since)), "fuzz": report}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--rate", type=float, default=10_000.0, help="fuzz frames per second")
    ap.add_argument("--baseline-s", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    log_dir = Path(tempfile.mkdtemp(prefix="bench-fuzz-"))
    start = Starter(log_dir)
    s = Stack(start, log_dir, speed=1.0, sim_faults=Faults())
    try:
        s.arm_and_take_off(timeout=60.0)
        s.wait(lambda: s.mode() == HOLD, 5.0, "HOLD")
        s.wait_sim(2.0, 10.0)
        ref = s.sim.messages("LOCAL_POSITION_NED", SIM, time.monotonic() - 1.0)
        hold = tuple(sum(getattr(m, k) for m in ref) / len(ref) for k in "xyz")
        base = phase(s, hold, args.baseline_s, None)
        ports = sorted(udp_ports_of(s.sitl.pid) | udp_ports_of(s.ap.pid) | udp_ports_of(s.sim_proxy.pid))
        cmd = [sys.executable, "-m", "tests.reliability.fuzzer", *[str(p) for _, p in ports], "--frames",
               str(args.frames), "--seconds", str(args.frames / args.rate * 3 + 60), "--rate", str(args.rate),
               "--seed", str(args.seed)]
        fuzzed = phase(s, hold, None, cmd)
        ap_c, sim_c = counters(s.gcs, AP), counters(s.sim, SIM)
        alive = {"quad-sitl": s.sitl.popen.poll() is None, "quad-autopilot": s.ap.popen.poll() is None,
                 "quad-proxy": s.sim_proxy.popen.poll() is None}
        mode = s.mode()
    finally:
        s.close()
        start.stop_all()
    f = fuzzed["fuzz"]
    print(f"bench_fuzz: {f['frames']} frames in {f['datagrams']} datagrams to {len(ports)} ports "
          f"({', '.join(f'{h}' for h in f['targets'])}) in {f['wall_s']:.1f} s wall; mix {f['kinds']}; "
          f"{f['protected']} flight commands re-addressed away from the vehicle")
    print(f"{'':18}{'baseline':>12}{'fuzzed':>12}{'ratio':>8}")
    for key, label, fmt in (("loop_hz", "control loop Hz", "{:.1f}"), ("worst_m", "worst from hold m", "{:.3f}"),
                            ("sim_s", "simulated s", "{:.1f}"), ("wall_s", "wall s", "{:.1f}"),
                            ("heartbeats", "heartbeats", "{:d}")):
        b, z = base[key], fuzzed[key]
        ratio = (z / b) if isinstance(b, (int, float)) and b else float("nan")
        print(f"{label:18}{fmt.format(b):>12}{fmt.format(z):>12}{ratio:>8.2f}")
    print(f"real-time factor  {base['sim_s'] / base['wall_s']:>12.2f}{fuzzed['sim_s'] / fuzzed['wall_s']:>12.2f}")
    print(f"autopilot refused: {ap_c}")
    print(f"simulator refused: {sim_c}")
    print(f"alive after the run: {alive}; mode {'HOLD' if mode == HOLD else mode}; logs in {log_dir}")
    print(f"load average at the end (1, 5, 15 min): {', '.join(f'{v:.1f}' for v in os.getloadavg())} on "
          f"{os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
