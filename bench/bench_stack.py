"""The full stack's speed (issue 6): figures, never assertions.

    python bench/bench_stack.py [--runs 3] [--duration 60] [--quick] [--only NAME ...]

1. ``stack``: ``quad-gcs run`` (quad-sitl + quad-autopilot + quad-gcs, three processes over
   UDP, lockstep, physics 1 kHz, IMU and control 250 Hz, camera 30 Hz rendered and
   detected, the full EKF and control, links signed as ``quad-gcs run`` signs them), the
   demo's tracking flight (figure-8, 1 m/s, wind 0.45,0.15) of ``--duration`` s: real-time
   factor (report.json's, simulated over wall time of the whole run), median of ``--runs``.
2. ``transport``: in the same invocation, two bare pymavlink processes exchanging
   HIL_SENSOR / HIL_ACTUATOR_CONTROLS in lockstep at 250 Hz (``bench_sitl``'s pair), and
   the ratio of (1) to it.
3. ``compute``: from the same flights, the autopilot's per-sample compute (receive to send:
   p50, p99, max, printed by quad-autopilot on exit) and the SITL's cost per simulated
   second by part (printed by quad-sitl on exit); and ``stack_inprocess`` (the same loop in
   one process, CPU time per part, no scheduler).
4. ``growth``: compute-bound RTF (in-process, CPU time) against the IMU rate (100, 250,
   500, 1000 Hz) and the camera resolution (160x120 to 640x480); the full stack's RTF over
   a 10-minute flight against a 1-minute one.
5. ``memory``: peak RSS of each process (from the flights) and the start-up time of each
   program (spawn to its first HEARTBEAT; ``quad-gcs --help`` to exit).
6. ``parallel``: two ``quad-gcs run`` side by side (a sweep's two workers): both RTFs.

The last line is ``SUMMARY {json}`` (``bench/run_all.py`` collects it into its table).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import select
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
BIN = Path(sys.executable).parent
SUMMARY: dict[str, object] = {}


from mavio.ports import free_udp_ports as _free_ports  # noqa: E402  # loopback UDP ports free now


def _program(name: str) -> list[str]:
    script = BIN / name
    return [str(script)] if script.exists() else [sys.executable, "-m", {"quad-sitl": "sitl.app",
                                                                        "quad-autopilot": "autopilot.app",
                                                                        "quad-gcs": "groundstation.cli"}[name]]


def _peak_rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


# --- 1, 3, 5: one full-stack flight ------------------------------------------------------------
def _track_rtf(run_dir: str) -> float | None:
    """TRACK's real-time factor of a run whose report lacks it (a base tree's): this tree's
    ``groundstation.metrics.track_rtf`` over the run's tlogs."""
    try:
        from groundstation import metrics
        from groundstation.runner import load_run

        d = load_run(run_dir)
        t_end = float(d.truth_pos[-1, 0]) if d.truth_pos.shape[0] else None
        v = metrics.track_rtf(d.wall_sim, metrics.phase_intervals(d.modes, "TRACK", t_end))
        return None if v is None else round(v, 2)
    except Exception:       # a run without tlogs: no figure
        return None


def flight(duration: float, out: str, extra: list[str] | None = None, env: dict | None = None) -> dict:
    """One ``quad-gcs run`` of the demo flight; its report figures and the children's exit lines
    (``env``: extra environment of the run and its children, e.g. QUADTRACK_SITL_SPIN_US)."""
    cmd = _program("quad-gcs") + ["run", "--trajectory", "figure8", "--speed", "1.0", "--altitude", "1.0",
                                   "--wind", "0.45,0.15", "--duration", str(duration), "--out", out,
                                   "--no-plots", "--no-progress"] + (extra or [])
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ, **env) if env else None)
    gcs_rss = 0.0
    while proc.poll() is None:
        rss = _peak_rss_mb(proc.pid)
        gcs_rss = max(gcs_rss, rss or 0.0)
        time.sleep(0.5)
    output = proc.stdout.read()
    wall = time.monotonic() - t0
    res = {"wall_s": wall, "gcs_rss_mb": gcs_rss, "exit": proc.returncode}
    try:
        report = json.loads(Path(out, "report.json").read_text())
    except (OSError, ValueError):
        res["error"] = output[-500:]
        return res
    res.update(status=report.get("status"), rtf=report.get("timing", {}).get("rtf"),
               track_rtf=report.get("timing", {}).get("track_rtf") or _track_rtf(out),
               rms_m=report.get("tracking", {}).get("rms_m"), in_view_pct=report.get("tracking", {}).get("in_view_pct"))
    ap = _read(Path(out, "autopilot.log"))
    m = re.search(r"per-sample compute in CPU time: p50 (\d+) us, p99 (\d+) us, max (\d+) us", ap)
    if m:
        res.update(ap_cpu_p50_us=int(m[1]), ap_cpu_p99_us=int(m[2]), ap_cpu_max_us=int(m[3]))
    m = re.search(r"per-sample compute \(receive to send\): p50 (\d+) us, p99 (\d+) us, max (\d+) us, "
                  r"mean (\d+) us over (\d+) samples; peak RSS (\d+) MB", ap)
    if m:
        res.update(ap_p50_us=int(m[1]), ap_p99_us=int(m[2]), ap_max_us=int(m[3]), ap_mean_us=int(m[4]),
                   ap_rss_mb=int(m[6]))
    sl = _read(Path(out, "sitl.log"))
    m = re.search(r"cost: physics ([\d.]+) ms, sensors ([\d.]+) ms, camera ([\d.]+) ms \((\d+) frames(?:, \d+ not drawn)?\), "
                  r"link ([\d.]+) ms per simulated s; peak RSS (\d+) MB", sl)
    if m:
        res.update(sitl_physics_ms=float(m[1]), sitl_sensors_ms=float(m[2]), sitl_camera_ms=float(m[3]),
                   sitl_link_ms=float(m[5]), sitl_rss_mb=int(m[6]))
    m = re.search(r"critical path \(echo read -> next HIL_SENSOR sent\): p50 (\d+) us, p99 (\d+) us, max (\d+) us, "
                  r"mean (\d+) us", sl)
    if m:
        res.update(sitl_crit_p50_us=int(m[1]), sitl_crit_p99_us=int(m[2]), sitl_crit_mean_us=int(m[4]))
    m = re.search(r"critical path of the ticks with a camera frame: p50 (\d+) us, p99 (\d+) us, max (\d+) us, "
                  r"mean (\d+) us over (\d+) samples", sl)
    if m:
        res.update(sitl_crit_frame_p50_us=int(m[1]), sitl_crit_frame_mean_us=int(m[4]), sitl_frame_ticks=int(m[5]))
    # the pipelined lockstep (an actuator latency): how often the echo came before the next tick was ready
    m = re.search(r"pipelined lockstep .*?next tick computed before the echo: p50 (\d+) us.*?mean (\d+) us over \d+ "
                  r"samples; the echo already there when it was ready on (\d+) of (\d+) ticks; the ticks with a camera "
                  r"frame: p50 (\d+) us.*?mean (\d+) us over \d+ samples, the echo already there on (\d+) of (\d+)", sl)
    if m:
        res.update(sitl_ahead_p50_us=int(m[1]), sitl_ahead_mean_us=int(m[2]),
                   sitl_ahead_late_pct=100.0 * int(m[3]) / max(int(m[4]), 1), sitl_ahead_frame_p50_us=int(m[5]),
                   sitl_ahead_frame_mean_us=int(m[6]), sitl_ahead_frame_late_pct=100.0 * int(m[7]) / max(int(m[8]), 1))
    m = re.search(r"\((\d+) frames, (\d+) not drawn\)", sl)
    if m:
        res.update(sitl_frames=int(m[1]), sitl_frames_skipped=int(m[2]))
    # the camera's latency and the share of its work done while waiting for the echo (docs/sitl.md)
    m = re.search(r"camera: latency ([\d.]+) ms; ([\d.]+) of ([\d.]+) ms per simulated s done while waiting", sl)
    if m:
        res.update(sitl_cam_latency_ms=float(m[1]), sitl_cam_idle_ms=float(m[2]), sitl_cam_ms=float(m[3]))
    # CPU seconds of the two lockstep processes while streaming: simulated time over their sum is
    # what the pair reaches when nothing else wants the CPUs (the hand-offs' own CPU included,
    # not the time spent waiting for a busy CPU) -- the figure this shared machine cannot spoil
    sim = re.search(r"stopped at ([\d.]+) s simulated", sl)
    cpu_sitl = re.search(r"CPU ([\d.]+) s since the autopilot came", sl)
    cpu_ap = re.search(r"CPU ([\d.]+) s since the first sample", ap)
    if sim and cpu_sitl and cpu_ap:
        res.update(sim_s=float(sim[1]), cpu_sitl_s=float(cpu_sitl[1]), cpu_ap_s=float(cpu_ap[1]),
                   rtf_cpu=float(sim[1]) / max(float(cpu_sitl[1]) + float(cpu_ap[1]), 1e-9))
    return res


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def bench_stack(runs: int, duration: float, tmp: str, baseline: bool = True) -> list[dict]:
    print(f"\n[1] full stack, quad-gcs run, {duration:g} s tracking flight, {runs} runs"
          + (" (each followed by the bare pymavlink pair, for a ratio taken at the same load)" if baseline else ""))
    import bench_sitl

    results = []
    for k in range(runs):
        r = flight(duration, os.path.join(tmp, f"stack{k}"))
        if baseline:
            r["transport_rtf"] = bench_sitl.baseline_rtf(5.0)
        results.append(r)
        cpu = (f", CPU-bound {r['rtf_cpu']:.1f}x (sitl {r['cpu_sitl_s']:.1f} s + autopilot {r['cpu_ap_s']:.1f} s "
               f"CPU for {r['sim_s']:.0f} s simulated)") if "rtf_cpu" in r else ""
        print(f"    run {k + 1}: RTF {r.get('rtf')}x (TRACK alone {r.get('track_rtf')}x), status {r.get('status')}, RMS {r.get('rms_m')} m, "
              f"in view {r.get('in_view_pct')} %, wall {r['wall_s']:.1f} s, load {os.getloadavg()[0]:.1f}{cpu}",
              flush=True)
        if "sitl_crit_mean_us" in r:
            print(f"           sitl critical path p50 {r['sitl_crit_p50_us']} / mean {r['sitl_crit_mean_us']} us "
                  f"(camera ticks p50 {r.get('sitl_crit_frame_p50_us')} / mean {r.get('sitl_crit_frame_mean_us')} us), "
                  f"autopilot receive-to-send p50 {r.get('ap_p50_us')} / mean {r.get('ap_mean_us')} us, "
                  f"frames {r.get('sitl_frames')} ({r.get('sitl_frames_skipped')} not drawn)"
                  + (f", camera latency {r['sitl_cam_latency_ms']:g} ms: {r['sitl_cam_idle_ms']:g} of "
                     f"{r['sitl_cam_ms']:g} ms/s in the waits" if "sitl_cam_latency_ms" in r else ""), flush=True)
    rtfs = [r["rtf"] for r in results if r.get("rtf")]
    if rtfs:
        SUMMARY["stack_rtf_median"] = round(statistics.median(rtfs), 2)
        print(f"    median RTF {statistics.median(rtfs):.2f}x (min {min(rtfs):.2f}, max {max(rtfs):.2f})")
    tracks = [r["track_rtf"] for r in results if r.get("track_rtf")]
    if tracks:     # the set-up's simulated length varies with the ground station's round trips
        SUMMARY["stack_track_rtf_median"] = round(statistics.median(tracks), 2)
        print(f"    median RTF of TRACK alone {statistics.median(tracks):.2f}x (min {min(tracks):.2f}, "
              f"max {max(tracks):.2f})")
    ratios = [r["rtf"] / r["transport_rtf"] for r in results if r.get("rtf") and r.get("transport_rtf")]
    if ratios:
        SUMMARY["stack_over_transport"] = round(statistics.median(ratios), 2)
        print(f"    full stack / bare pymavlink pair, run by run: "
              + ", ".join(f"{r['rtf']:.1f}/{r['transport_rtf']:.1f}" for r in results if r.get("transport_rtf"))
              + f" -> median ratio {statistics.median(ratios):.2f}")
    cpus = [r["rtf_cpu"] for r in results if r.get("rtf_cpu")]
    if cpus:
        SUMMARY["stack_rtf_cpu_median"] = round(statistics.median(cpus), 1)
        print(f"    median CPU-bound RTF of the lockstep pair {statistics.median(cpus):.1f}x")
    return results


# --- 2: the transport floor ----------------------------------------------------------------------
def bench_transport(seconds: float = 10.0) -> float:
    import bench_sitl

    print("\n[2] transport floor: bare pymavlink HIL_SENSOR <-> HIL_ACTUATOR_CONTROLS, two processes, 250 Hz")
    rtf = bench_sitl.baseline_rtf(seconds)
    print(f"    {rtf:.1f}x real time")
    SUMMARY["transport_rtf"] = round(rtf, 1)
    return rtf


# --- 3: compute split ----------------------------------------------------------------------------
def report_compute(results: list[dict]) -> None:
    print("\n[3] per-sample compute of the autopilot (receive to send) and the SITL's cost split, from the flights")
    for k, r in enumerate(results):
        if "ap_cpu_p50_us" in r:
            print(f"    run {k + 1}: autopilot in CPU time p50 {r['ap_cpu_p50_us']} us, p99 {r['ap_cpu_p99_us']} us, "
                  f"max {r['ap_cpu_max_us']} us")
        if "ap_p50_us" in r:
            print(f"    run {k + 1}: autopilot p50 {r['ap_p50_us']} us, p99 {r['ap_p99_us']} us, max {r['ap_max_us']} us"
                  f" | sitl per simulated s: physics {r.get('sitl_physics_ms')} ms, sensors {r.get('sitl_sensors_ms')}"
                  f" ms, camera {r.get('sitl_camera_ms')} ms, link {r.get('sitl_link_ms')} ms")
        if "sitl_crit_p50_us" in r:
            print(f"    run {k + 1}: sitl critical path (echo read -> next HIL_SENSOR sent, wall): p50 "
                  f"{r['sitl_crit_p50_us']} us, p99 {r['sitl_crit_p99_us']} us, mean {r['sitl_crit_mean_us']} us")
    p99 = [r["ap_p99_us"] for r in results if "ap_p99_us" in r]
    if p99:
        SUMMARY["ap_p50_us"] = statistics.median(r["ap_p50_us"] for r in results if "ap_p50_us" in r)
        SUMMARY["ap_p99_us"] = statistics.median(p99)
        SUMMARY["ap_max_us"] = max(r["ap_max_us"] for r in results if "ap_max_us" in r)
    crit = [r["sitl_crit_p50_us"] for r in results if "sitl_crit_p50_us" in r]
    if crit:
        SUMMARY["sitl_critical_p50_us"] = statistics.median(crit)
    cpu99 = [r["ap_cpu_p99_us"] for r in results if "ap_cpu_p99_us" in r]
    if cpu99:
        SUMMARY["ap_cpu_p50_us"] = statistics.median(r["ap_cpu_p50_us"] for r in results if "ap_cpu_p50_us" in r)
        SUMMARY["ap_cpu_p99_us"] = statistics.median(cpu99)


def inprocess(seconds: float, **kw) -> dict:
    from stack_inprocess import InProcessStack

    st = InProcessStack(**kw)
    try:
        wall = st.fly(seconds)
        cpu = sum(st.cost.values())
        sim_s = st.sim.time_s
        return {"phase": st.phase, "sim_s": sim_s, "rtf_cpu": sim_s / cpu, "rtf_wall": sim_s / wall,
                "us_per_tick": {k: v / st.ticks * 1e6 for k, v in st.cost.items()},
                "ap": st.ap.compute_times.summary()}
    finally:
        st.close()


def bench_inprocess(seconds: float) -> None:
    print(f"\n[3b] the same loop in one process (stack_inprocess), {seconds:g} s of TRACK: CPU time per tick")
    r = inprocess(seconds)
    parts = ", ".join(f"{k} {v:.0f}" for k, v in r["us_per_tick"].items())
    print(f"    compute-bound RTF {r['rtf_cpu']:.1f}x (CPU), {r['rtf_wall']:.1f}x (wall); us/tick: {parts}")
    print(f"    autopilot per-sample: {r['ap']}")
    SUMMARY["inprocess_rtf_cpu"] = round(r["rtf_cpu"], 1)


# --- 4: growth -----------------------------------------------------------------------------------
def bench_growth(seconds: float, long_duration: float, short_duration: float, tmp: str) -> None:
    print(f"\n[4] growth: compute-bound RTF (in-process, CPU) against IMU rate and camera resolution, {seconds:g} s TRACK")
    for hz in (100, 250, 500, 1000):
        r = inprocess(seconds, imu_hz=hz)
        print(f"    IMU {hz:5d} Hz: {r['rtf_cpu']:6.1f}x  ({r['phase']})", flush=True)
        SUMMARY[f"growth_imu{hz}_rtf"] = round(r["rtf_cpu"], 1)
    for w, h in ((160, 120), (320, 240), (640, 480)):
        r = inprocess(seconds, camera=(w, h))
        print(f"    camera {w}x{h}: {r['rtf_cpu']:6.1f}x  ({r['phase']})", flush=True)
        SUMMARY[f"growth_cam{w}_rtf"] = round(r["rtf_cpu"], 1)
    print(f"    flight length: the full stack, {short_duration:g} s against {long_duration:g} s")
    short = flight(short_duration, os.path.join(tmp, "short"))
    long_ = flight(long_duration, os.path.join(tmp, "long"))
    if short.get("rtf") and long_.get("rtf"):
        ratio = long_["rtf"] / short["rtf"]
        print(f"    {short_duration:g} s: RTF {short['rtf']}x; {long_duration:g} s: RTF {long_['rtf']}x "
              f"(ratio {ratio:.3f}); peak RSS sitl {short.get('sitl_rss_mb')} -> {long_.get('sitl_rss_mb')} MB, "
              f"autopilot {short.get('ap_rss_mb')} -> {long_.get('ap_rss_mb')} MB")
        SUMMARY["long_over_short_rtf"] = round(ratio, 3)
    if short.get("rtf_cpu") and long_.get("rtf_cpu"):
        ratio = long_["rtf_cpu"] / short["rtf_cpu"]
        print(f"    CPU-bound RTF of the pair (independent of the machine's other load): {short['rtf_cpu']:.2f}x -> "
              f"{long_['rtf_cpu']:.2f}x (ratio {ratio:.3f})")
        SUMMARY["long_over_short_rtf_cpu"] = round(ratio, 3)


# --- 5: memory and start-up ----------------------------------------------------------------------
def _first_heartbeat(cmd: list[str], listen: socket.socket | None, poke: tuple[str, int] | None,
                     timeout: float = 20.0) -> float | None:
    from pymavlink.dialects.v20 import common as mavlink

    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        sock = listen or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if poke is not None:
            sock.bind(("127.0.0.1", 0))

        class W:
            def write(self, b):
                if poke is not None:
                    sock.sendto(b, poke)

        mav = mavlink.MAVLink(W(), 255, 190)
        mav.robust_parsing = True
        while time.monotonic() - t0 < timeout:
            if poke is not None:
                mav.heartbeat_send(6, 8, 0, 0, 0)
            r, _, _ = select.select([sock], [], [], 0.02)
            if r:
                data = sock.recv(65535)
                for m in mav.parse_buffer(data) or []:
                    if m.get_type() == "HEARTBEAT":
                        return time.monotonic() - t0
        return None
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def bench_startup(results: list[dict]) -> None:
    print("\n[5] peak RSS (from the flights) and start-up (spawn to first HEARTBEAT)")
    for key, name in (("sitl_rss_mb", "quad-sitl"), ("ap_rss_mb", "quad-autopilot"), ("gcs_rss_mb", "quad-gcs")):
        vals = [r[key] for r in results if r.get(key)]
        if vals:
            print(f"    {name:15s} peak RSS {max(vals):.0f} MB")
            SUMMARY[f"rss_{name.split('-')[1]}_mb"] = round(max(vals))
    sim_port, ctl_port = _free_ports(2)
    t_sitl = _first_heartbeat(_program("quad-sitl") + ["--autopilot", f"udpin:127.0.0.1:{sim_port}", "--control",
                                                       f"udpin:127.0.0.1:{ctl_port}"], None, ("127.0.0.1", ctl_port))
    listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listen.bind(("127.0.0.1", 0))
    gcs_port = listen.getsockname()[1]
    (sim2,) = _free_ports(1)
    t_ap = _first_heartbeat(_program("quad-autopilot") + ["--sim", f"udpout:127.0.0.1:{sim2}", "--gcs",
                                                          f"udpout:127.0.0.1:{gcs_port}"], listen, None)
    listen.close()
    t0 = time.monotonic()
    subprocess.run(_program("quad-gcs") + ["--help"], cwd=ROOT, capture_output=True, timeout=60)
    t_gcs = time.monotonic() - t0
    for name, t in (("quad-sitl", t_sitl), ("quad-autopilot", t_ap), ("quad-gcs --help", t_gcs)):
        print(f"    {name:15s} ready in {t:.2f} s" if t is not None else f"    {name:15s} no HEARTBEAT")
        if t is not None:
            SUMMARY[f"startup_{name.split()[0].split('-')[1]}_s"] = round(t, 2)


# --- 6: two flights side by side -----------------------------------------------------------------
def bench_parallel(duration: float, tmp: str) -> None:
    import concurrent.futures as cf

    print(f"\n[6] two quad-gcs run side by side ({duration:g} s flights)")
    with cf.ThreadPoolExecutor(2) as pool:
        futs = [pool.submit(flight, duration, os.path.join(tmp, f"par{k}")) for k in range(2)]
        res = [f.result() for f in futs]
    for k, r in enumerate(res):
        print(f"    flight {k + 1}: RTF {r.get('rtf')}x, status {r.get('status')}, RMS {r.get('rms_m')} m")
    rtfs = [r["rtf"] for r in res if r.get("rtf")]
    if len(rtfs) == 2:
        SUMMARY["parallel_rtf"] = f"{rtfs[0]:.1f} + {rtfs[1]:.1f}"


# --- 7: the lockstep waits: spin budgets A/B ------------------------------------------------------
def bench_spin(duration: float, runs: int, budgets: list[float], tmp: str, which: str = "both") -> None:
    """Flights interleaved (budget after budget, ``runs`` rounds) at each spin cap of the
    lockstep waits (``which``: quad-sitl's QUADTRACK_SITL_SPIN_US, quad-autopilot's
    QUADTRACK_AP_SPIN_US, or both; 0 = block in select): RTF, CPU-bound RTF, CPU of each."""
    names = {"sitl": ["QUADTRACK_SITL_SPIN_US"], "ap": ["QUADTRACK_AP_SPIN_US"],
             "both": ["QUADTRACK_SITL_SPIN_US", "QUADTRACK_AP_SPIN_US"]}[which]
    print(f"\n[7] lockstep waits ({which}): spin caps {budgets} us, {runs} interleaved rounds of {duration:g} s")
    res: dict[float, list[dict]] = {b: [] for b in budgets}
    for k in range(runs):
        for b in budgets:
            r = flight(duration, os.path.join(tmp, f"spin{b:g}_{k}"), env={n: f"{b:g}" for n in names})
            res[b].append(r)
            sl = _read(Path(tmp, f"spin{b:g}_{k}", "sitl.log"))
            crit = re.search(r"critical path \(echo read -> next HIL_SENSOR sent\): p50 (\d+) us", sl)
            hits = re.search(r"lockstep wait: .*?hit (\d+), miss (\d+), block (\d+), contended (\d+)", sl)
            extra = (f", sitl critical path p50 {crit[1]} us" if crit else "") + \
                    (f", sitl spin hit/miss/block/contended {hits[1]}/{hits[2]}/{hits[3]}/{hits[4]}" if hits else "")
            print(f"    spin {b:5g} us: RTF {r.get('rtf')}x{extra}, CPU-bound {r.get('rtf_cpu', 0):.1f}x (sitl "
                  f"{r.get('cpu_sitl_s', 0):.1f} s + autopilot {r.get('cpu_ap_s', 0):.1f} s CPU), RMS {r.get('rms_m')} m, "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)
    base = budgets[0]
    med0 = statistics.median([r["rtf"] for r in res[base] if r.get("rtf")] or [float("nan")])
    for b in budgets:
        rtfs = [r["rtf"] for r in res[b] if r.get("rtf")]
        if rtfs:
            print(f"    spin {b:5g} us: median RTF {statistics.median(rtfs):.2f}x, "
                  f"{statistics.median(rtfs) / med0:.2f} of spin {base:g}")
            SUMMARY[f"spin_{b:g}_rtf"] = round(statistics.median(rtfs), 2)


# --- 8: A/B against an older tree -------------------------------------------------------------
def bench_ab(base_root: str, runs: int, duration: float, tmp: str, base_env: dict | None = None,
             now_env: dict | None = None) -> None:
    """Flights alternating an older tree (a ``git worktree`` at ``base_root``, run with
    PYTHONPATH pointing at it) and this one, in the same minutes, each followed by the bare
    pymavlink pair; medians and the ratios (now / base). ``base_env`` / ``now_env``: more
    environment for each side's flights (--base-env / --now-env: e.g. this tree against itself
    with another QUADTRACK_SITL_SERVO_DELAY)."""
    import bench_sitl

    print(f"\n[8] A/B: {base_root} {base_env or ''} against this tree {now_env or ''}, {runs} alternated rounds "
          f"of {duration:g} s")
    res: dict[str, list[dict]] = {"base": [], "now": []}
    for k in range(runs):
        for name in ("base", "now"):
            env = dict({"PYTHONPATH": base_root}, **(base_env or {})) if name == "base" else (now_env or None)
            r = flight(duration, os.path.join(tmp, f"ab_{name}{k}"), env=env)
            r["transport_rtf"] = bench_sitl.baseline_rtf(5.0)
            res[name].append(r)
            print(f"    {name} {k + 1}: RTF {r.get('rtf')}x (TRACK {r.get('track_rtf')}x), CPU-bound {r.get('rtf_cpu', 0):.2f}x (sitl "
                  f"{r.get('cpu_sitl_s', 0):.2f} s + autopilot {r.get('cpu_ap_s', 0):.2f} s for {r.get('sim_s', 0):.0f} s "
                  f"simulated), RMS {r.get('rms_m')} m, in view {r.get('in_view_pct')} %, bare pair "
                  f"{r['transport_rtf']:.1f}x, load {os.getloadavg()[0]:.1f}; sitl critical path p50 "
                  f"{r.get('sitl_crit_p50_us')} / mean {r.get('sitl_crit_mean_us')} us (frame ticks mean "
                  f"{r.get('sitl_crit_frame_mean_us')} us)"
                  + (f", built ahead p50 {r['sitl_ahead_p50_us']} / mean {r['sitl_ahead_mean_us']} us, the echo there "
                     f"first on {r['sitl_ahead_late_pct']:.0f} % (frame ticks: mean {r['sitl_ahead_frame_mean_us']} us, "
                     f"{r['sitl_ahead_frame_late_pct']:.0f} %)" if "sitl_ahead_p50_us" in r else "")
                  + ", autopilot p50 "
                  f"{r.get('ap_p50_us')} / mean {r.get('ap_mean_us')} us", flush=True)
    med = {}
    for name, rs in res.items():
        ok = [r for r in rs if r.get("rtf") and r.get("rtf_cpu")]
        if not ok:
            return
        med[name] = (statistics.median(r["rtf"] for r in ok), statistics.median(r["rtf_cpu"] for r in ok),
                     statistics.median(r["cpu_sitl_s"] / r["sim_s"] * 4000.0 for r in ok),
                     statistics.median(r["cpu_ap_s"] / r["sim_s"] * 4000.0 for r in ok),
                     statistics.median(r.get("track_rtf") or 0.0 for r in ok))
        print(f"    {name}: median RTF {med[name][0]:.2f}x (TRACK alone {med[name][4]:.2f}x), CPU-bound "
              f"{med[name][1]:.2f}x, CPU per tick quad-sitl {med[name][2]:.0f} us, quad-autopilot {med[name][3]:.0f} us")
    print(f"    now / base: RTF {med['now'][0] / med['base'][0]:.2f}"
          + (f" (TRACK alone {med['now'][4] / med['base'][4]:.2f})" if med["base"][4] else "")
          + f", CPU-bound {med['now'][1] / med['base'][1]:.2f}")
    SUMMARY["ab_rtf_ratio"] = round(med["now"][0] / med["base"][0], 2)


def _env_pairs(ap, items: list[str]) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            ap.error(f"expected NAME=VALUE, got {item!r}")
        out[name] = value
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0, help="tracking seconds of each full-stack flight")
    ap.add_argument("--long", type=float, default=600.0, help="the long flight of the growth figure [s]")
    ap.add_argument("--inprocess-seconds", type=float, default=20.0)
    ap.add_argument("--quick", action="store_true", help="1 run of 20 s, a 120 s long flight, 8 s in-process")
    ap.add_argument("--only", nargs="*", default=None,
                    help="stack transport compute growth memory parallel spin ab (default: all but spin and ab)")
    ap.add_argument("--spin-us", type=float, nargs="*", default=[0.0, 500.0],
                    help="[7] spin: the spin caps to compare (the first is the baseline)")
    ap.add_argument("--spin-which", choices=("sitl", "ap", "both"), default="both",
                    help="[7] spin: whose lockstep wait spins")
    ap.add_argument("--base-tree", metavar="DIR",
                    help="[8] ab: an older tree (git worktree add DIR COMMIT) to alternate with this one")
    ap.add_argument("--base-env", action="append", default=[], metavar="NAME=VALUE",
                    help="[8] ab: an environment variable of the base side's flights (repeatable), e.g. "
                         "QUADTRACK_SITL_SERVO_DELAY=0")
    ap.add_argument("--now-env", action="append", default=[], metavar="NAME=VALUE",
                    help="[8] ab: an environment variable of this tree's flights (repeatable), e.g. "
                         "QUADTRACK_SITL_SERVO_DELAY=0.004")
    args = ap.parse_args()
    if args.quick:
        args.runs, args.duration, args.long, args.inprocess_seconds = 1, 20.0, 120.0, 8.0
    only = set(args.only or ("stack", "transport", "compute", "growth", "memory", "parallel"))
    with tempfile.TemporaryDirectory(prefix="bench_stack_") as tmp:
        results: list[dict] = []
        if only & {"stack", "compute", "memory"}:
            results = bench_stack(args.runs, args.duration, tmp)
        if "transport" in only:
            bench_transport()
        if "compute" in only:
            report_compute(results)
            bench_inprocess(args.inprocess_seconds)
        if "growth" in only:
            bench_growth(args.inprocess_seconds, args.long, 60.0 if not args.quick else 20.0, tmp)
        if "memory" in only:
            bench_startup(results)
        if "parallel" in only:
            bench_parallel(args.duration, tmp)
        if "spin" in only:
            bench_spin(args.duration, args.runs, args.spin_us, tmp, args.spin_which)
        if "ab" in only:
            if not args.base_tree:
                ap.error("--only ab needs --base-tree DIR")
            bench_ab(args.base_tree, args.runs, args.duration, tmp, _env_pairs(ap, args.base_env),
                     _env_pairs(ap, args.now_env))
    print("SUMMARY " + json.dumps(SUMMARY), flush=True)


if __name__ == "__main__":
    main()
