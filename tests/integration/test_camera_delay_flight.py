"""A tracking flight whose camera measurements arrive late: quad-sitl with a camera latency of
8 ms (``--camera-latency-ms`` through quad-gcs run's children's environment: each frame's
LANDING_TARGET, stamped with its capture tick, published two ticks later), so the autopilot
fuses every one after its capture. Fused with the state of the later sample the line of sight
was misregistered (4 ms, one tick: RMS 0.073-0.076 m, in view 91-94 % in 30 s demo flights);
fused with the state at its stamp it tracks nearly as the undelayed camera does (this flight,
seed 3: 0.042 m undelayed, 0.044 m at 8 ms; in view 99.2-99.4 %)."""
from __future__ import annotations

import json
import os
import re
import subprocess

import pytest

from .conftest import console_command

pytestmark = [pytest.mark.integration, pytest.mark.timeout(170)]


def test_a_deferred_camera_tracks_as_an_undelayed_one(tmp_path):
    out = tmp_path / "run"
    cmd = [*console_command("quad-gcs", "groundstation.cli"), "run", "--trajectory", "figure8", "--speed", "1.0",
           "--altitude", "1.0", "--wind", "0.45,0.15", "--duration", "15", "--seed", "3", "--out", str(out),
           "--no-plots", "--no-progress"]
    env = dict(os.environ, QUADTRACK_SITL_CAMERA_LATENCY_MS="8")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=140, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    log = (out / "autopilot.log").read_text()
    m = re.search(r"camera: (\d+) measurements fused, (\d+) at an earlier capture time \(delay mean ([\d.]+) ms", log)
    assert m, log[-2000:]
    fused, delayed, mean_ms = int(m[1]), int(m[2]), float(m[3])
    assert fused > 15 * 25 and delayed > 0.9 * fused and 7.9 <= mean_ms <= 8.1, m[0]
    tr = json.loads((out / "report.json").read_text())["tracking"]
    assert tr["in_view_pct"] >= 98.5, tr
    assert tr["rms_m"] < 0.055, tr
