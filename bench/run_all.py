"""Run every benchmark under bench/ (each prints its own figures and its in-process baseline),
then ONE summary table of their headline figures.

Usage: ``make bench`` or ``python bench/run_all.py [NAME ...] [-- ARGS for bench_stack]``.
Figures, never assertions. Each bench's output streams as it runs; the headline figures
are read back from it: ``bench_stack`` prints a ``SUMMARY {json}`` line, the others are
matched by the patterns below (one row each when the line is there).
"""

import json
import pathlib
import re
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent

# (bench, label, regex with one or two groups, unit)
PATTERNS = [
    ("physics", "RK4 step, float + math", r"float \+ math \(Multirotor\.step\):\s+([\d.]+) us/step", "us"),
    ("physics", "RK4 step, numpy baseline / float", r"ratio numpy / float\s+:\s+([\d.]+) x", "x"),
    ("sensors_camera", "camera frame (render + extract)", r"camera frame total \(render \+ extract\)\s+([\d.]+) us", "us"),
    ("control", "Cascade.update p50 / p99", r"Cascade\.update \(TRACK, target in view\): p50\s+([\d.]+) us\s+p99\s+([\d.]+)", "us"),
    ("ekf", "EKF 250 Hz step p50 / p99", r"full 250 Hz IMU step .*?: p50 ([\d.]+) us\s+p99 ([\d.]+) us", "us"),
    ("sitl", "SITL compute-bound RTF", r"total\s+[\d.]+ ms per simulated s\s+-> compute-bound RTF ([\d.]+)x", "x"),
    ("sitl", "bare pymavlink pair (baseline)", r"baseline: bare pymavlink sender .*?: ([\d.]+)x real time", "x"),
    ("sitl", "quad-sitl <-> echo client", r"quad-sitl lockstep \(--spin-us 0\) <-> echo client: ([\d.]+)x", "x"),
    ("timeline", "lockstep tick mean / busy after the send / hand-offs",
     r"timeline: tick mean ([\d.]+) us; busy after the send ([\d.]+) us .*?; hand-offs ([\d.]+) us", "us"),
    ("tick", "quad-sitl tick alone p50, models / compiled", r"median p50: models ([\d.]+) us -> compiled ([\d.]+) us", "us"),
]
STACK_LABELS = {
    "stack_rtf_median": ("full stack lockstep RTF (median)", "x"),
    "stack_rtf_cpu_median": ("full stack, CPU-bound RTF of the pair (median)", "x"),
    "transport_rtf": ("transport floor (bare pymavlink pair)", "x"),
    "stack_over_transport": ("full stack / transport floor", ""),
    "ap_p50_us": ("autopilot per-sample p50", "us"),
    "ap_p99_us": ("autopilot per-sample p99", "us"),
    "ap_max_us": ("autopilot per-sample max", "us"),
    "ap_cpu_p50_us": ("autopilot per-sample p50, CPU time", "us"),
    "ap_cpu_p99_us": ("autopilot per-sample p99, CPU time", "us"),
    "inprocess_rtf_cpu": ("one-process loop, compute-bound RTF", "x"),
    "growth_imu100_rtf": ("one-process RTF, IMU 100 Hz (no take-off: pre-arm)", "x"),
    "growth_imu250_rtf": ("one-process RTF, IMU 250 Hz", "x"),
    "growth_imu500_rtf": ("one-process RTF, IMU 500 Hz", "x"),
    "growth_imu1000_rtf": ("one-process RTF, IMU 1000 Hz", "x"),
    "growth_cam160_rtf": ("one-process RTF, camera 160x120", "x"),
    "growth_cam320_rtf": ("one-process RTF, camera 320x240", "x"),
    "growth_cam640_rtf": ("one-process RTF, camera 640x480", "x"),
    "long_over_short_rtf": ("RTF 10-min / 1-min flight", ""),
    "long_over_short_rtf_cpu": ("CPU-bound RTF 10-min / 1-min flight", ""),
    "rss_sitl_mb": ("quad-sitl peak RSS", "MB"),
    "rss_autopilot_mb": ("quad-autopilot peak RSS", "MB"),
    "rss_gcs_mb": ("quad-gcs peak RSS", "MB"),
    "startup_sitl_s": ("quad-sitl start-up", "s"),
    "startup_autopilot_s": ("quad-autopilot start-up", "s"),
    "startup_gcs_s": ("quad-gcs start-up (--help)", "s"),
    "parallel_rtf": ("two flights side by side, RTF each", "x"),
}


def _run(script: pathlib.Path, args: list[str]) -> tuple[int, str]:
    proc = subprocess.Popen([sys.executable, str(script), *args], cwd=HERE.parent, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines = []
    for line in proc.stdout:
        sys.stdout.write(line)
        sys.stdout.flush()
        lines.append(line)
    return proc.wait(), "".join(lines)


def headlines(name: str, text: str) -> list[tuple[str, str, str]]:
    rows = []
    for bench, label, pattern, unit in PATTERNS:
        if bench != name:
            continue
        m = re.search(pattern, text)
        if m:
            rows.append((name, label, " / ".join(m.groups()) + (f" {unit}" if unit else "")))
    for line in text.splitlines():
        if line.startswith("SUMMARY "):
            try:
                summary = json.loads(line[8:])
            except ValueError:
                continue
            for key, value in summary.items():
                label, unit = STACK_LABELS.get(key, (key, ""))
                rows.append((name, label, f"{value}" + (f" {unit}" if unit else "")))
    return rows


def main(argv: list[str]) -> int:
    stack_args: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, stack_args = argv[:i], argv[i + 1:]
    wanted = set(argv)
    scripts = sorted(p for p in HERE.glob("bench_*.py") if not wanted or p.stem in wanted or p.stem[6:] in wanted)
    failures = 0
    table: list[tuple[str, str, str]] = []
    for script in scripts:
        print(f"\n=== {script.stem} ===", flush=True)
        t0 = time.perf_counter()
        rc, text = _run(script, stack_args if script.stem == "bench_stack" else [])
        print(f"--- {script.stem}: exit {rc}, {time.perf_counter() - t0:.1f} s", flush=True)
        failures += rc != 0
        table.extend(headlines(script.stem[6:], text))
        if rc != 0:
            table.append((script.stem[6:], "exit code", str(rc)))
    if table:
        w0 = max(len(r[0]) for r in table)
        w1 = max(len(r[1]) for r in table)
        print("\n=== summary ===")
        print(f"{'bench':<{w0}}  {'figure':<{w1}}  value")
        for bench, label, value in table:
            print(f"{bench:<{w0}}  {label:<{w1}}  {value}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
