"""MAVLink 2 signing: key files, signed mavio links (what is refused and counted), and a signed
stack that flies in lockstep through a lossy, duplicating proxy while strangers try their luck."""
import os
import stat
import subprocess
import time

import pytest

from mavio.link import mavlink, open_link
from mavio.proxy import Faults
from mavio.signing import (SIGNING_EPOCH, KeyFileError, enable_signing, key_from_passphrase, load_key,
                           new_key, rejections, signing_timestamp, write_key)

from tests.integration.conftest import console_command, free_udp_ports
from tests.integration.flight_helpers import AP, HOLD, LAND, SIM, Station

from .stack import Stack

M = mavlink
pytestmark = pytest.mark.timeout(90)


# --- key files -------------------------------------------------------------------------------------
def test_key_file_round_trip_mode_and_clear_errors(tmp_path, monkeypatch):
    key = new_key()
    path = write_key(str(tmp_path / "k" / "signing.key"), key)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert load_key(path).secret == key.secret
    assert key.fingerprint in open(path).read() and key.fingerprint not in repr(key.secret)
    assert bytes(key.secret).hex() not in repr(key)            # the repr never shows the secret
    with pytest.raises(KeyFileError, match="exists already"):
        write_key(path, key)
    os.chmod(path, 0o644)
    with pytest.raises(KeyFileError, match="chmod 600"):
        load_key(path)
    monkeypatch.setenv("QUADTRACK_SIGNING_INSECURE_OK", "1")
    warned = []
    assert load_key(path, warn=warned.append).secret == key.secret and "0644" in warned[0]
    monkeypatch.delenv("QUADTRACK_SIGNING_INSECURE_OK")
    cases = {"short": "# c\nabcd\n", "nonhex": "zz" * 32 + "\n", "two": ("ab" * 32 + "\n") * 2,
             "empty": "# only a comment\n", "zero": "00" * 32 + "\n"}
    for name, text in cases.items():
        p = tmp_path / f"{name}.key"
        p.write_text(text)
        os.chmod(p, 0o600)
        with pytest.raises(KeyFileError) as exc:
            load_key(str(p))
        assert str(p) in str(exc.value), name
    binary = tmp_path / "bin.key"
    binary.write_bytes(b"\xff\xfe" * 40)
    os.chmod(binary, 0o600)
    with pytest.raises(KeyFileError, match="non-ASCII"):
        load_key(str(binary))
    with pytest.raises(KeyFileError, match="cannot read"):
        load_key(str(tmp_path / "missing.key"))
    import hashlib
    assert key_from_passphrase("correct horse").secret == hashlib.sha256(b"correct horse").digest()  # as MAVProxy


def test_programs_refuse_a_bad_key_file_with_one_line(tmp_path):
    bad = tmp_path / "bad.key"
    bad.write_text("not a key\n")
    os.chmod(bad, 0o600)
    for cmd in (console_command("quad-autopilot", "autopilot.app") + ["--gcs", "udpout:127.0.0.1:9"],
                console_command("quad-sitl", "sitl.app"),
                console_command("quad-gcs", "groundstation.cli") + []):
        args = cmd + ["--signing-key", str(bad)] + (["status"] if "quad-gcs" in cmd[0] else [])
        r = subprocess.run(args, capture_output=True, text=True, timeout=30)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and str(bad) in lines[0] and "64 hex digits" in lines[0], r.stderr


def test_quad_gcs_signing_setup_creates_and_installs_keys(tmp_path):
    gcs = console_command("quad-gcs", "groundstation.cli")
    main, inst = tmp_path / "a" / "signing.key", tmp_path / "vehicle"
    r = subprocess.run(gcs + ["--json", "signing", "setup", str(main), "--install", str(inst)],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    import json
    out = json.loads(r.stdout)
    copy = inst / "signing.key"
    assert load_key(str(main)).secret == load_key(str(copy)).secret
    assert out["fingerprint"] == load_key(str(copy)).fingerprint
    assert stat.S_IMODE(os.stat(copy).st_mode) == 0o600
    again = subprocess.run(gcs + ["signing", "setup", str(main)], capture_output=True, text=True, timeout=30)
    assert again.returncode == 1 and "exists already" in again.stderr
    assert load_key(str(main)).secret == load_key(str(copy)).secret          # untouched
    pw = subprocess.run(gcs + ["signing", "setup", str(main), "--force", "--passphrase", "pw"],
                        capture_output=True, text=True, timeout=30)
    assert pw.returncode == 0 and load_key(str(main)).secret == key_from_passphrase("pw").secret


# --- signed links ----------------------------------------------------------------------------------
class Pair:
    """A udpin server and a udpout client, both mavio links, the server signing with ``key``."""

    def __init__(self, key):
        port, = free_udp_ports(1)
        self.port = port
        self.server = open_link(f"udpin:127.0.0.1:{port}", system=1, component=1)
        self.state = enable_signing(self.server, key, 3)
        self.others = []

    def client(self, key=None, link_id=5, system=255):
        c = open_link(f"udpout:127.0.0.1:{self.port}", system=system, component=190)
        if key is not None:
            enable_signing(c, key, link_id)
        self.others.append(c)
        return c

    def received(self, quiet=0.05):
        out = []
        while True:
            got = self.server.recv(timeout=quiet)
            if not got:
                return out
            out += got

    def close(self):
        for link in [self.server] + self.others:
            link.close()


@pytest.fixture
def pair():
    made = []

    def make(key):
        p = Pair(key)
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


class Tap:
    """Wraps a link's write to keep a copy of every datagram sent (to replay it)."""

    def __init__(self, link):
        self.frames = []
        self._write = link.write
        link.write = self.write
        link.mav.file = link

    def write(self, buf):
        self.frames.append(bytes(buf))
        self._write(buf)


def test_only_validly_signed_fresh_frames_get_through_and_each_refusal_is_counted(pair):
    key = new_key()
    p = pair(key)
    good = p.client(key)
    tap = Tap(good)
    unsigned = p.client()
    wrong = p.client(new_key())
    good.mav.heartbeat_send(6, 8, 0, 0, 4)
    for _ in range(3):
        unsigned.mav.heartbeat_send(6, 8, 0, 0, 4)
        wrong.mav.heartbeat_send(6, 8, 0, 0, 4)
    unsigned.mav.heartbeat_send(6, 8, 0, 0, 4, force_mavlink1=True)   # MAVLink 1 cannot be signed
    got = p.received()
    assert [(m.get_type(), m._signed) for m in got] == [("HEARTBEAT", True)]
    assert p.server.live_clients() == [good._sock.getsockname()]       # strangers are not served
    for frame in tap.frames:                                             # a replay of what was sent
        good._sock.sendto(frame, good._dest)
    assert p.received() == []
    assert rejections(p.server) == {"unsigned": 4, "bad_signature": 3, "replayed": 1}
    # the reply is signed and the client takes it; the stranger hears nothing
    p.server.mav.statustext_send(6, b"hello")
    assert [m.text for m in good.recv(timeout=0.5)] == ["hello"]
    assert unsigned.recv(timeout=0.1) == []


def test_a_forged_frame_cannot_poison_a_stream_and_old_recordings_are_refused(pair):
    key = new_key()
    p = pair(key)
    good = p.client(key, link_id=9)
    good.mav.heartbeat_send(6, 8, 0, 0, 4)
    assert len(p.received()) == 1
    # same stream (link 9, system 255, component 190), a timestamp far in the future, a bad signature:
    # pymavlink's own check would record that timestamp and then refuse every genuine frame
    forger = p.client(new_key(), link_id=9)
    forger.mav.signing._stamp = 2**47
    forger.mav.heartbeat_send(6, 8, 0, 0, 4)
    good.mav.heartbeat_send(6, 8, 0, 0, 4)
    got = p.received()
    assert len(got) == 1 and got[0]._signed
    assert rejections(p.server)["bad_signature"] == 1
    # a validly signed frame from two minutes ago, on a stream the server never saw: a recording
    old = p.client(key, link_id=10)
    old.mav.signing._clock = lambda: time.time() - 120.0
    old.mav.heartbeat_send(6, 8, 0, 0, 4)
    assert p.received() == [] and rejections(p.server)["replayed"] == 1


def test_timestamps_follow_the_wall_clock_increase_and_survive_a_restart(pair):
    key = new_key()
    p = pair(key)
    c = p.client(key)
    tap = Tap(c)
    for _ in range(50):
        c.mav.heartbeat_send(6, 8, 0, 0, 4)
    stamps = [int.from_bytes(f[-12:-6], "little") for f in tap.frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert abs(stamps[-1] - signing_timestamp()) < 100_000                  # within 1 s: 10 us units
    assert abs(signing_timestamp(SIGNING_EPOCH + 1.0) - 100_000) == 0      # since 2015-01-01
    # a restarted program (a new link, same key, same link id): later stamps, accepted as fresh.
    # The burst above ran 50 stamps (0.5 ms) ahead of the wall clock; a restart takes far longer
    c.close()
    time.sleep(0.005)
    again = p.client(key)
    tap2 = Tap(again)
    again.mav.heartbeat_send(6, 8, 0, 0, 4)
    assert int.from_bytes(tap2.frames[0][-12:-6], "little") > stamps[-1]
    assert len(p.received()) == 51


# --- a signed stack ---------------------------------------------------------------------------------
@pytest.mark.integration
def test_signed_stack_flies_in_lockstep_through_loss_and_duplicates_and_refuses_strangers(start_process, tmp_path):
    key_path = tmp_path / "signing.key"
    write_key(str(key_path), new_key())
    # lockstep through a proxy that loses, duplicates and reorders on the simulator link: a
    # duplicate of a signed frame is a replay (refused); a lost one is resent
    faults = Faults(loss=0.05, duplicate=0.05, reorder=0.02)
    s = Stack(start_process, tmp_path, sim_faults=faults, gcs_faults=Faults(), key_path=key_path,
              ap_params={"FS_GCS_ENABLE": 1, "FS_GCS_TMO": 1.0, "FS_GCS_LAND_T": 1.0})
    strangers = []
    try:
        s.wait(lambda: s.sim.msg(SIM, "HEARTBEAT") is not None, 20.0, "the simulator's heartbeat (signed)")
        reply = s.sim.param_set("SIM_LOCKSTEP_TMO", 0.005, target=SIM)   # resend lost samples after 5 ms
        assert reply.param_value == pytest.approx(0.005)
        # strangers on the ground-station port: unsigned, and signed with another key
        unsigned = Station(f"udpout:127.0.0.1:{s.gcs_port}")
        wrong = Station(f"udpout:127.0.0.1:{s.gcs_port}")
        enable_signing(wrong.link, new_key(), 7)
        strangers = [unsigned, wrong]
        s.arm_and_take_off(timeout=60.0)
        t_sim = s.sim_time()
        s.wait_sim(1.0, 30.0)
        assert s.sim_time() >= t_sim + 1.0                      # lockstep moved on through the losses
        v = s.vehicle_truth()
        assert abs(-v.z - 1.0) < 0.15
        for st in strangers:
            st.link.mav.command_long_send(1, 1, M.MAV_CMD_NAV_LAND, 0, *([0.0] * 7))
            st.pump(0.3)
            assert st.msg(AP, "HEARTBEAT") is None and st.msg(AP, "COMMAND_ACK") is None   # not served, not obeyed
        s.pump(0.5)
        assert s.mode() == HOLD
        # a replayed signed PARAM_SET does not change the value back
        tap = Tap(s.gcs.link)
        assert s.gcs.param_set("FS_TGT_TMO", 2.0).param_value == pytest.approx(2.0)
        first = [f for f in tap.frames if f[7] == M.MAVLINK_MSG_ID_PARAM_SET][0]
        assert s.gcs.param_set("FS_TGT_TMO", 1.0).param_value == pytest.approx(1.0)
        s.gcs.link._sock.sendto(first, s.gcs.link._dest)
        s.pump(0.3)
        assert s.gcs.param_get("FS_TGT_TMO").param_value == pytest.approx(1.0)
        counters = s.gcs.counters(AP, "replayed")
        sim_counters = s.sim.counters(SIM, "replayed")
        proxy = s.sim_proxy.stats()
        print(f"signed lockstep through loss: autopilot refused {counters}, simulator refused {sim_counters}; "
              f"proxy duplicated {proxy['up']['duplicated']} up / {proxy['down']['duplicated']} down, dropped "
              f"{proxy['up']['dropped']} / {proxy['down']['dropped']}")
        assert counters["unsigned"] >= 2 and counters["bad_sig"] >= 2      # heartbeats and the LANDs
        assert counters["replayed"] >= 1 + proxy["down"]["duplicated"] // 2
        assert sim_counters["replayed"] >= proxy["up"]["duplicated"] // 2
        # the uplink fails (the proxy drops everything from us to the autopilot): the strangers
        # still send, but refused heartbeats are no ground station: HOLD, then LAND
        mark = time.monotonic()
        s.gcs_proxy.set("up", Faults(loss=1.0))

        def strangers_keep_talking():
            for st in strangers:
                st.pump(0.0)      # their (refused) heartbeats, twice a second
            return True

        s.wait(lambda: strangers_keep_talking() and s.gcs.text_seen("ground-station link lost", AP, since=mark),
               10.0, "the GCS-loss failsafe")
        s.wait(lambda: strangers_keep_talking() and s.mode() == LAND, 10.0, "LAND after FS_GCS_LAND_T")
        s.wait(lambda: -s.vehicle_truth().z < 0.1, 30.0, "the descent")
    finally:
        for st in strangers:
            st.close()
        s.close()
    assert s.ap.terminate_and_wait(3.0) == 0 and s.sitl.terminate_and_wait(3.0) == 0
    assert "rejected input: rx_bad" in s.ap.stderr() and "replayed" in s.sitl.stderr()
