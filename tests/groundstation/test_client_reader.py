"""quad-gcs's reader (MavClient): the high-rate streams checked on arrival and unpacked on
demand (LAZY_TYPES), the readers in SCHED_BATCH, the receive buffer and its drop count.

A raw loopback socket plays the vehicle: it learns the client's address from its HEARTBEAT and
sends it datagrams of random frames packed by pymavlink. What the client records and shows must
be what an eager pymavlink decode of the same frames gives."""
from __future__ import annotations

import os
import random
import socket
import threading
import time

import pytest

from groundstation.client import LAZY_TYPES, MavClient
from mavio import signing as msigning
from mavio.link import Link, mavlink
from mavio.ports import free_udp_port
from mavio.tlog import TlogWriter, read_tlog


def _server():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(3.0)
    return sock


def _client_addr(sock):
    while True:
        data, addr = sock.recvfrom(4096)
        if data:
            return addr


def _random_messages(rng, n):
    """A mix of lazy (the truth copies, telemetry) and eager (HEARTBEAT, STATUSTEXT) messages."""
    out = []
    for _ in range(n):
        k = rng.randrange(8)
        f = lambda: rng.uniform(-50.0, 50.0)  # noqa: E731
        if k == 0:
            out.append(mavlink.MAVLink_hil_state_quaternion_message(
                rng.randrange(1 << 40), [f() for _ in range(4)], f(), f(), f(), rng.randrange(-10**7, 10**7),
                rng.randrange(-10**7, 10**7), rng.randrange(-10**5, 10**5), *(rng.randrange(-3000, 3000) for _ in range(3)),
                rng.randrange(0, 60000), rng.randrange(0, 60000), *(rng.randrange(-3000, 3000) for _ in range(3))))
        elif k == 1:
            out.append(mavlink.MAVLink_local_position_ned_message(rng.randrange(1 << 31), *(f() for _ in range(6))))
        elif k == 2:
            out.append(mavlink.MAVLink_attitude_message(rng.randrange(1 << 31), *(f() for _ in range(6))))
        elif k == 3:
            out.append(mavlink.MAVLink_landing_target_message(
                rng.randrange(1 << 40), 0, mavlink.MAV_FRAME_BODY_FRD, f(), f(), f(), f(), f(), f(), f(), f(),
                [1.0, 0.0, 0.0, 0.0], 3, 1))
        elif k == 4:
            out.append(mavlink.MAVLink_camera_image_captured_message(
                rng.randrange(1 << 31), rng.randrange(1 << 40), 0, 0, 0, 0, 0, [1.0, 0.0, 0.0, 0.0],
                rng.randrange(1 << 20), 1, b""))
        elif k == 5:
            out.append(mavlink.MAVLink_global_position_int_message(
                rng.randrange(1 << 31), *(rng.randrange(-10**6, 10**6) for _ in range(4)),
                *(rng.randrange(-3000, 3000) for _ in range(3)), rng.randrange(36000)))
        elif k == 6:
            out.append(mavlink.MAVLink_heartbeat_message(2, 12, 0, rng.randrange(1 << 30), 4, 3))
        else:
            out.append(mavlink.MAVLink_statustext_message(6, f"note {rng.randrange(1000)}".encode(), 0, 0))
    return out


def _fields(m):
    d = m.to_dict()
    return {k: v for k, v in d.items() if k != "mavpackettype"}


@pytest.mark.parametrize("drain", [0.0, 0.01], ids=["per-datagram", "drained-10ms"])
@pytest.mark.parametrize("signed", [False, True])
def test_lazy_frames_record_and_show_what_an_eager_decode_gives(tmp_path, signed, drain):
    rng = random.Random(7 if signed else 8)
    key = msigning.new_key() if signed else None
    server = _server()
    port = server.getsockname()[1]
    tlog = TlogWriter(str(tmp_path / "c.tlog"))
    client = MavClient(f"udpout:127.0.0.1:{port}", tlog=tlog, name="t", signing_key=key, drain_period=drain)
    try:
        addr = _client_addr(server)
        sender = Link(f"udpout:127.0.0.1:{addr[1]}", system=200, component=1)
        if signed:
            msigning.enable_signing(sender, key, 9)
        frames_sent, last = [], {}
        skipped = 0
        got = []
        q = None
        for burst in range(60):
            msgs = _random_messages(rng, rng.randrange(1, 7))
            buf = []
            for m in msgs:
                b = bytes(m.pack(sender.mav))
                sender.mav.seq = (sender.mav.seq + 1) % 256
                if burst == 30 and not buf:
                    skipped += 1            # a frame lost on the way: a sequence gap
                    continue
                buf.append(b)
            if burst == 40:                 # a listener from here on sees messages, not frames
                q = client.listen(lambda m: m.get_type() == "ATTITUDE")
            if burst == 50:                 # a corrupted lazy frame (its CRC): dropped, counted
                bad = bytearray(bytes(mavlink.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0).pack(sender.mav)))
                sender.mav.seq = (sender.mav.seq + 1) % 256
                skipped += 1
                bad[12] ^= 0xFF
                buf.append(bytes(bad))
            if not buf:
                continue
            server.sendto(b"".join(buf), addr)
            frames_sent.extend(b for b in buf if b is not buf[-1] or burst != 50)
            time.sleep(0.002)
        time.sleep(0.3)
        # the latest of each (system, type) as an eager decode gives it
        dec = mavlink.MAVLink(None)
        dec.robust_parsing = True
        for b in frames_sent:
            m = dec.decode(bytearray(b))
            last[(m.get_srcSystem(), m.get_type())] = m
        for (system, mtype), want in last.items():
            have = client.get(system, mtype)
            assert have is not None and have.get_type() == mtype
            assert _fields(have) == _fields(want)
            assert client.get(system, mtype) is have     # unpacked once
        while q is not None and not q.empty():
            got.append(q.get_nowait())
        assert got and all(m.get_type() == "ATTITUDE" and hasattr(m, "roll") for m in got)
        assert client.received_frames == len(frames_sent)
        assert client.lost_frames == skipped
        assert client.link.stats["rx_bad"] >= 1
    finally:
        client.close()
        tlog.close()
        server.close()
    # the tlog holds every good frame the client received, byte for byte, in order
    recorded = [bytes(m.get_msgbuf()) for _, m in read_tlog(str(tmp_path / "c.tlog")) if m.get_srcSystem() == 200]
    assert recorded == frames_sent


def test_lazy_types_are_the_high_rate_streams():
    names = {c.msgname for c in LAZY_TYPES}
    assert {"HIL_STATE_QUATERNION", "LOCAL_POSITION_NED", "ATTITUDE", "LANDING_TARGET"} <= names
    # what the protocols wait for is never deferred
    assert not names & {"HEARTBEAT", "STATUSTEXT", "COMMAND_ACK", "PARAM_VALUE", "MISSION_ACK"}


def test_background_reader_is_sched_batch_and_the_caller_is_not():
    if not hasattr(os, "SCHED_BATCH"):
        pytest.skip("no SCHED_BATCH here")
    server = _server()
    before = os.sched_getscheduler(0)
    fg = MavClient(f"udpout:127.0.0.1:{server.getsockname()[1]}", name="fg")
    bg = MavClient(f"udpout:127.0.0.1:{server.getsockname()[1]}", name="bg", background=True)
    try:
        deadline = time.monotonic() + 2.0
        while os.sched_getscheduler(bg._thread.native_id) != os.SCHED_BATCH and time.monotonic() < deadline:
            time.sleep(0.01)
        assert os.sched_getscheduler(bg._thread.native_id) == os.SCHED_BATCH
        assert os.sched_getscheduler(fg._thread.native_id) == before
        assert os.sched_getscheduler(0) == before        # the caller (who starts the children) unchanged
    finally:
        fg.close()
        bg.close()
        server.close()


def test_receive_buffer_and_kernel_drops_are_counted():
    link = Link(f"udpin:127.0.0.1:{free_udp_port()}", system=255, component=190)
    try:
        assert link.rx_drops() == 0
        given = link.set_rcvbuf(4096)        # small: the kernel's minimum-ish
        assert given >= 4096
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        frame = bytes(mavlink.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0).pack(mavlink.MAVLink(None)))
        sent = 300
        for _ in range(sent):
            out.sendto(frame, ("127.0.0.1", link.endpoint.port))
        out.close()
        read = len(link.recv())
        drops = link.rx_drops()
        assert 0 < read < sent
        assert drops == sent - read          # every datagram either read or counted dropped
        assert link.set_rcvbuf(1 << 20) > given
    finally:
        link.close()


def test_background_reader_drains_on_its_period_not_per_datagram(tmp_path):
    """quad-gcs run's readers (background) wake on a wall period and read everything queued, in
    order: far fewer wake-ups than datagrams, the same frames in the tlog, nothing left behind
    by close() (what came after the last drain is read then)."""
    server = _server()
    tlog = TlogWriter(str(tmp_path / "d.tlog"))
    client = MavClient(f"udpout:127.0.0.1:{server.getsockname()[1]}", tlog=tlog, name="d", background=True,
                       drain_period=0.02)
    try:
        assert client.drain_period == 0.02
        addr = _client_addr(server)
        enc = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
        sent = []
        t0 = time.monotonic()
        for i in range(200):        # one datagram a ~1 ms, as a lockstep flight's telemetry comes
            frame = bytes(mavlink.MAVLink_attitude_message(i, 0.001 * i, 0, 0, 0, 0, 0).pack(enc))
            server.sendto(frame, addr)
            sent.append(frame)
            time.sleep(0.001)
        elapsed = time.monotonic() - t0
        wakeups = client.wakeups
        # per period at most one wake-up that found data (plus the first and a partial last)
        assert 1 <= wakeups <= elapsed / 0.02 + 3
        last = bytes(mavlink.MAVLink_attitude_message(999, 0, 0, 0, 0, 0, 0).pack(enc))
        server.sendto(last, addr)
        sent.append(last)
    finally:
        client.close()                  # at once: the last datagram is read by close()
        tlog.close()
        server.close()
    recorded = [bytes(m.get_msgbuf()) for _, m in read_tlog(str(tmp_path / "d.tlog")) if m.get_srcSystem() == 200]
    assert recorded == sent
    assert client.received_frames == len(sent) and client.lost_frames == 0


def test_drained_reader_answers_replies_at_once_not_on_its_period():
    """While a reply is awaited (a listener) the reader reads per datagram: a burst of round trips
    (a mission upload's ~200, a parameter list) must not wait a drain period each. With a 100 ms
    period, 30 commands answered at once take far less than the 1.5 s the period would cost."""
    server = _server()
    client = MavClient(f"udpout:127.0.0.1:{server.getsockname()[1]}", name="c", background=True,
                       drain_period=0.1)
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = mavlink.MAVLink(None)
    try:
        addr = _client_addr(server)
        time.sleep(0.15)                     # the reader in its drain period
        waits = []
        for _ in range(30):
            t0 = time.monotonic()
            result = {}
            th = threading.Thread(target=lambda: result.setdefault("r", client.command(400, (1, 0), retries=0)))
            th.start()
            while True:          # the vehicle: answer the COMMAND_LONG
                data, _ = server.recvfrom(4096)
                msgs = [m for m in (dec.parse_buffer(data) or []) if m.get_type() == "COMMAND_LONG"]
                if msgs:
                    break
            server.sendto(bytes(mavlink.MAVLink_command_ack_message(400, 0).pack(enc)), addr)
            th.join(2.0)
            waits.append(time.monotonic() - t0)
            assert result.get("r") == mavlink.MAV_RESULT_ACCEPTED
        assert sum(waits) < 0.75, f"30 round trips took {sum(waits):.2f} s"
    finally:
        client.close()
        server.close()


def test_drain_period_from_the_environment(monkeypatch):
    from groundstation import client as gclient

    monkeypatch.setenv("QUADTRACK_GCS_DRAIN_MS", "0")
    assert gclient._drain_period() == 0.0
    monkeypatch.setenv("QUADTRACK_GCS_DRAIN_MS", "5")
    assert gclient._drain_period() == 0.005
    for bad in ("fast", "-1", "1000"):
        monkeypatch.setenv("QUADTRACK_GCS_DRAIN_MS", bad)
        with pytest.raises(gclient.GcsError, match="QUADTRACK_GCS_DRAIN_MS"):
            gclient._drain_period()
    monkeypatch.delenv("QUADTRACK_GCS_DRAIN_MS")
    assert gclient._drain_period() == gclient.DRAIN_PERIOD_S
    server = _server()
    fg = MavClient(f"udpout:127.0.0.1:{server.getsockname()[1]}", name="fg")
    try:
        assert fg.drain_period == 0.0          # an interactive command reads per datagram, as before
    finally:
        fg.close()
        server.close()
