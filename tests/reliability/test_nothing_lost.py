"""Nothing lost: quad-gcs's tlogs after SIGINT / SIGTERM (the last frame before the signal is
in the file) and after SIGKILL (readable, complete up to the last flush); the autopilot's
parameter file after a SIGKILL in the middle of saving it (the old file or the new one, never
a broken one), and a corrupt parameter file is a clear error at start."""
import math
import os
import random
import signal
import socket
import struct
import subprocess
import time

import pytest

from autopilot.params import ParamFileError, ParamTable
from mavio.link import mavlink, open_link
from mavio.tlog import read_tlog

from tests.integration.conftest import autopilot_command, console_command, free_udp_ports
from tests.integration.flight_helpers import AP, Station

from .fuzzer import Fuzzer, udp_ports_of

M = mavlink
pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


class FakeVehicle:
    """Two udpin endpoints standing for the autopilot and the simulator that quad-gcs log records;
    the 'autopilot' streams NAMED_VALUE_INT frames counting up."""

    def __init__(self):
        self.ports = free_udp_ports(2)
        self.ap = open_link(f"udpin:127.0.0.1:{self.ports[0]}", system=1, component=1)
        self.sim = open_link(f"udpin:127.0.0.1:{self.ports[1]}", system=200, component=1)
        self.sent = 0
        self.fuzzed = 0

    def wait_for_client(self, timeout=15.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not (self.ap.live_clients() and self.sim.live_clients()):
            self.ap.recv(0.02)
            self.sim.recv(0.0)
        assert self.ap.live_clients() and self.sim.live_clients(), "quad-gcs log never sent its heartbeat"

    def stream(self, seconds: float, rate: float = 500.0, fuzz=None) -> None:
        """NAMED_VALUE_INT 'seq' frames; with ``fuzz`` = (Fuzzer, stranger socket, quad-gcs's ports),
        hostile datagrams too: from the vehicle's own address and from a stranger."""
        end = time.monotonic() + seconds
        next_hb = 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_hb:
                self.ap.mav.heartbeat_send(2, 12, 0, 0, 0)
                self.sim.mav.heartbeat_send(0, 8, 0, 0, 0)
                next_hb = now + 0.5
            self.ap.mav.named_value_int_send(0, b"seq", self.sent)
            self.sent += 1
            if fuzz is not None:
                fz, stranger, ports = fuzz
                client = self.ap.live_clients()[0]
                for _ in range(2):      # a flood would only measure the socket buffer (UDP drops)
                    self.ap._sock.sendto(fz.datagram()[1], client)
                    stranger.sendto(fz.datagram()[1], ports[self.sent % len(ports)])
                    self.fuzzed += 2
            self.ap.recv(0.0)
            time.sleep(1.0 / rate)

    def close(self):
        self.ap.close()
        self.sim.close()


def _log_process(fake, path):
    return subprocess.Popen(console_command("quad-gcs", "groundstation.cli")
                            + ["--vehicle-url", f"udpout:127.0.0.1:{fake.ports[0]}",
                               "--sim-url", f"udpout:127.0.0.1:{fake.ports[1]}", "--timeout", "15",
                               "log", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _seqs(path):
    return [m.value for _, m in read_tlog(str(path)) if m.get_type() == "NAMED_VALUE_INT"]


@pytest.mark.parametrize("sig, hostile", [(signal.SIGINT, False), (signal.SIGTERM, True)])
def test_tlog_holds_the_last_frame_before_sigint_or_sigterm(tmp_path, sig, hostile):
    """With ``hostile``, quad-gcs is also fuzzed while it records: by its own vehicle (frames
    that pass its filters and reach its parser and handlers) and by a stranger on its ports."""
    fake = FakeVehicle()
    path = tmp_path / "both.tlog"
    proc = _log_process(fake, path)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        fake.wait_for_client()
        fuzz = None
        if hostile:
            ports = sorted(udp_ports_of(proc.pid))
            fuzz = (Fuzzer(seed=31), stranger, ports)
        fake.stream(0.6, fuzz=fuzz)
        fake.stream(0.1)                 # (so that the last frames are ours, not the fuzzer's)
        proc.send_signal(sig)            # right after the last frame: no pause to let it be read
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        fake.close()
        stranger.close()
    assert proc.returncode == 0, err
    seqs = [v for v in _seqs(path) if 0 <= v < fake.sent]        # fuzz frames may be NAMED_VALUE_INTs too
    ours = sorted(set(seqs))
    assert ours == list(range(fake.sent)), f"{len(ours)} of {fake.sent} frames, last {ours[-1:]}"
    if hostile:
        print(f"quad-gcs log: {fake.fuzzed} hostile datagrams while recording {fake.sent} frames; exit 0")


def test_tlog_after_sigkill_is_readable_up_to_the_last_flush(tmp_path):
    fake = FakeVehicle()
    path = tmp_path / "both.tlog"
    proc = _log_process(fake, path)
    try:
        fake.wait_for_client()
        fake.stream(1.2)
        sent_before = fake.sent
        fake.stream(0.7)                 # the writer flushes at least every 0.5 s while frames come
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
        fake.close()
    seqs = _seqs(path)                   # parses: every record is whole up to the last flush
    assert seqs[:sent_before] == list(range(sent_before)), (len(seqs), sent_before)
    assert seqs == list(range(len(seqs)))
    # the raw layout: 8-byte big-endian stamps, each followed by one whole frame (a partial
    # record can only be the tail, never in the middle)
    data = path.read_bytes()
    i = records = 0
    while i + 8 + 12 <= len(data):
        stamp, = struct.unpack(">Q", data[i:i + 8])
        assert abs(stamp / 1e6 - time.time()) < 120
        frame_len = 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
        i += 8 + frame_len
        records += 1
    assert records >= len(seqs) and len(data) - i < 8 + 12 + 255 + 13


def test_parameter_save_killed_midway_leaves_the_old_or_the_new_file(start_process, tmp_path):
    """The autopilot saves (PREFLIGHT_STORAGE) over and over while its values change; it is
    killed at random moments; the file always loads and is one whole version."""
    params = tmp_path / "ap.parm"
    rng = random.Random(5)
    sim_port, gcs_port = free_udp_ports(2)
    written = {1.0}                     # TKO_HEIGHT values the file may hold (the default first)
    for attempt in range(2):      # killed while saving; then loaded at start, and killed again
        ap = start_process(autopilot_command(sim_port, gcs_port, "--params", str(params)), name="quad-autopilot")
        gcs = Station(f"udpout:127.0.0.1:{gcs_port}")
        try:
            gcs.wait_for(lambda: gcs.msg(AP, "HEARTBEAT"), 20.0, "the autopilot")
            if params.exists():             # the previous run's file was loaded at start
                got = gcs.param_get("TKO_HEIGHT").param_value
                assert any(math.isclose(got, v, abs_tol=1e-6) for v in written), (got, written)
            deadline = time.monotonic() + rng.uniform(0.4, 0.9)
            k = 0
            while time.monotonic() < deadline:
                value = round(0.3 + 0.01 * rng.randrange(200), 2)
                gcs.link.mav.param_set_send(1, 1, b"TKO_HEIGHT", value, M.MAV_PARAM_TYPE_REAL32)
                written.add(value)
                gcs.link.mav.command_long_send(1, 1, M.MAV_CMD_PREFLIGHT_STORAGE, k, 1, 0, 0, 0, 0, 0, 0)
                k += 1
                gcs.pump(0.004)
            ap.popen.send_signal(signal.SIGKILL)      # in the middle of a save, or between two
            ap.popen.wait(5)
        finally:
            gcs.close()
        table = ParamTable()
        table.load_file(str(params))                 # never broken
        assert any(math.isclose(table["TKO_HEIGHT"], v, abs_tol=1e-6) for v in written)
        assert len(params.read_text().splitlines()) == len(table) + 1    # header + every parameter
    leftovers = [n for n in os.listdir(tmp_path) if n.startswith(".params-")]
    print(f"2 SIGKILLs while saving: file whole each time; {len(leftovers)} temporary file(s) left behind")


def test_corrupt_parameter_files_are_clear_errors_at_start(tmp_path):
    cases = {
        "garbage": (b"\x00\xff\x13binary\x00\n", "not a text parameter file"),
        "truncated": (b"TKO_HEIGHT 1.2\nFS_TGT_TMO 1.", None),          # a cut-off last line still parses
        "cut name": (b"TKO_HEIGHT 1.2\nFS_TG", "expected 'NAME VALUE'"),
        "nan": (b"TKO_HEIGHT nan\n", "not a finite number"),
        "range": (b"TKO_HEIGHT 55\n", "outside its range"),
        "unknown": (b"NO_SUCH_PARAM 1\n", "NO_SUCH_PARAM"),
    }
    for name, (content, expected) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.parm"
        path.write_bytes(content)
        table = ParamTable()
        if expected is None:
            table.load_file(str(path))
            continue
        with pytest.raises(ParamFileError) as exc:
            table.load_file(str(path))
        assert str(path) in str(exc.value) and expected in str(exc.value), (name, exc.value)
        assert table["TKO_HEIGHT"] == ParamTable()["TKO_HEIGHT"]       # nothing applied
    # and the program: one line, exit 2
    bad = tmp_path / "garbage.parm"
    r = subprocess.run(console_command("quad-autopilot", "autopilot.app") + ["--params", str(bad), "--gcs",
                                                                             "udpout:127.0.0.1:9"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "not a text parameter file" in lines[0]
