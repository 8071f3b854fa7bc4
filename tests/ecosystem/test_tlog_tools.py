"""pymavlink's ``mavlogdump.py`` reads our tlogs (mavio.tlog: 8-byte big-endian Unix time in us
before each frame), with ``--types`` and ``--format csv``.

A real recording: quad-sitl and quad-autopilot on free ports, ``quad-gcs log`` records both
links for a few seconds.  mavlogdump's output is compared message by message with what
``mavio.tlog.read_tlog`` parses from the same file (type filter, order, time stamps, values).
"""
from __future__ import annotations

import csv
import io
import math
import subprocess
import sys
from pathlib import Path

import pytest

from mavio.tlog import read_tlog
from tests.integration.conftest import autopilot_command, console_command, free_udp_ports, sitl_command

pytestmark = pytest.mark.integration

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"   # installed with pymavlink


@pytest.fixture(scope="module")
def recorded_tlog(tmp_path_factory):
    """A tlog of both links of a running SITL + autopilot (module scope: recorded once)."""
    tmp = tmp_path_factory.mktemp("tlog")
    sim_port, ctl_port, gcs_port = free_udp_ports(3)
    procs = []
    logs = []
    try:
        for name, cmd in (("quad-sitl", sitl_command(sim_port, ctl_port)),
                          ("quad-autopilot", autopilot_command(sim_port, gcs_port))):
            log = open(tmp / f"{name}.log", "wb")
            logs.append(log)
            procs.append(subprocess.Popen([str(c) for c in cmd], stdout=log, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL))
        path = tmp / "flight.tlog"
        rec = subprocess.run(console_command("quad-gcs", "groundstation.cli")
                             + ["--vehicle-url", f"udpout:127.0.0.1:{gcs_port}", "--sim-url",
                                f"udpout:127.0.0.1:{ctl_port}", "log", str(path), "--duration", "2.5"],
                             capture_output=True, text=True, timeout=30)
        assert rec.returncode == 0, rec.stdout + rec.stderr
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for log in logs:
            log.close()
    return path


def mavlogdump(*args: str) -> str:
    assert MAVLOGDUMP.exists(), f"{MAVLOGDUMP} missing: pymavlink installs it"
    out = subprocess.run([sys.executable, str(MAVLOGDUMP), *args], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def ours(path: Path, types: set[str]):
    return [(t, m) for t, m in read_tlog(str(path)) if m.get_type() in types]


def test_mavlogdump_csv_with_types_matches_our_reader(recorded_tlog):
    types = ("ATTITUDE", "LOCAL_POSITION_NED")
    rows = list(csv.DictReader(io.StringIO(mavlogdump("--types", ",".join(types), "--format", "csv",
                                                      str(recorded_tlog)))))
    expected = ours(recorded_tlog, set(types))
    assert len(expected) > 100, "the recording should hold seconds of 50 Hz telemetry"
    assert len(rows) == len(expected)
    # every row is one message: exactly its type's columns are filled
    for row, (t_unix, m) in zip(rows, expected):
        kind = m.get_type()
        other = types[1 - types.index(kind)]
        assert float(row["timestamp"]) == pytest.approx(t_unix, abs=1e-5)
        assert int(row[f"{kind}.time_boot_ms"]) == m.time_boot_ms
        for f in (("roll", "pitch", "yaw") if kind == "ATTITUDE" else ("x", "y", "z", "vx", "vy", "vz")):
            assert math.isclose(float(row[f"{kind}.{f}"]), getattr(m, f), rel_tol=1e-7, abs_tol=1e-12)
        assert row[f"{other}.time_boot_ms"] == ""
    stamps = [float(r["timestamp"]) for r in rows]
    assert stamps == sorted(stamps)


def test_mavlogdump_text_with_types_filters(recorded_tlog):
    text = mavlogdump("--types", "HEARTBEAT", str(recorded_tlog))
    lines = [ln for ln in text.splitlines() if ln.strip()]
    expected = ours(recorded_tlog, {"HEARTBEAT"})
    assert expected and len(lines) == len(expected)
    assert all(": HEARTBEAT {" in ln for ln in lines)
    # the autopilot (PX4 numbering), the simulator and the target all appear
    assert {m.get_srcSystem() for _, m in expected} >= {1, 200, 201}
    assert sum("autopilot : 12" in ln for ln in lines) == sum(m.autopilot == 12 for _, m in expected) > 0
