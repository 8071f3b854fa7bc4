"""Link.write_frames: on UDP the frames go out as one datagram to each client (udpin) or to the
peer (udpout), decoded in order by pymavlink, in datagrams of at most BATCH_BYTES; the tlog keeps
each frame as its own record, and the frame counter counts frames. One frame is an ordinary
write."""
import socket

from pymavlink import mavutil

from mavio.link import BATCH_BYTES, mavlink, open_link
from mavio.tlog import TlogWriter
from tests.integration.conftest import free_udp_ports


def _frames(n):
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        m = enc.attitude_encode(k, 0.1 * k, -0.2, 0.3, 0.0, 0.01, -0.01)
        out.append(m.pack(enc))
        enc.seq += 1
    return out


def _recv(sock):
    sock.settimeout(2.0)
    return sock.recv(65536)


def test_udpin_clients_each_get_one_datagram_and_the_tlog_each_frame(tmp_path):
    (port,) = free_udp_ports(1)
    tlog = TlogWriter(str(tmp_path / "out.tlog"))
    link = open_link(f"udpin:127.0.0.1:{port}", system=1, component=1, tlog=tlog)
    clients = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        hb = mavlink.MAVLink(None, 255, 190)
        for c in clients:
            c.connect(("127.0.0.1", port))
            c.send(hb.heartbeat_encode(6, 8, 0, 0, 0).pack(hb))
        link.recv(0.5)
        assert len(link.live_clients()) == 2
        frames = _frames(3)
        link.write_frames(frames)
        link.write_frames(frames[:1])
        for c in clients:
            assert _recv(c) == b"".join(frames)
            assert _recv(c) == frames[0]
            msgs = mavlink.MAVLink(None).parse_buffer(b"".join(frames))
            assert [m.time_boot_ms for m in msgs] == [0, 1, 2]
        assert link.stats["tx_frames"] == 4
        tlog.close()
        log = mavutil.mavlink_connection(str(tmp_path / "out.tlog"))
        got = []
        while (m := log.recv_match(type="ATTITUDE")) is not None:
            got.append(m.time_boot_ms)
        assert got == [0, 1, 2, 0]
    finally:
        link.close()
        for c in clients:
            c.close()


def test_udpout_peer_gets_one_datagram():
    (port,) = free_udp_ports(1)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", port))
    link = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    try:
        frames = _frames(4)
        link.write_frames(frames)
        assert _recv(peer) == b"".join(frames)
        assert link.stats["tx_frames"] == 4
    finally:
        link.close()
        peer.close()


def test_many_frames_are_cut_into_datagrams_under_the_mtu():
    (port,) = free_udp_ports(1)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", port))
    link = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [enc.file_transfer_protocol_encode(0, 1, 1, bytes([k + 1]) * 251).pack(enc) for k in range(12)]
    try:
        link.write_frames(frames)
        got = []
        while len(b"".join(got)) < len(b"".join(frames)):
            got.append(_recv(peer))
        assert b"".join(got) == b"".join(frames)
        assert len(got) > 1 and all(len(d) <= BATCH_BYTES for d in got)
        assert len(got) == -(-len(b"".join(frames)) // (len(frames[0]) * (BATCH_BYTES // len(frames[0]))))
    finally:
        link.close()
        peer.close()


def test_between_frames_is_called_every_yield_frames_of_a_datagram_and_changes_nothing(tmp_path):
    """A reader's hook between the frames of one datagram (quad-gcs run offers the CPU back there):
    called after every YIELD_FRAMES frames but not after the datagram's last, the same messages
    and tlog records either way."""
    from mavio.link import YIELD_FRAMES
    from mavio.tlog import read_tlog

    got = {}
    for hooked in (False, True):
        (port,) = free_udp_ports(1)
        tlog = TlogWriter(str(tmp_path / f"in{hooked}.tlog"))
        link = open_link(f"udpin:127.0.0.1:{port}", system=255, component=190, tlog=tlog)
        calls = []
        if hooked:
            link.between_frames = lambda: calls.append(link.stats["rx_frames"])
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sizes = (2 * YIELD_FRAMES + 3, 2 * YIELD_FRAMES, 1)
            for n in sizes:
                out.sendto(b"".join(bytes(f) for f in _frames(n)), ("127.0.0.1", port))
            msgs = []
            for _ in range(50):
                msgs += link.recv(0.1)
                if len(msgs) >= sum(sizes):
                    break
        finally:
            out.close()
            link.close()
            tlog.close()
        got[hooked] = ([m.get_msgbuf() for m in msgs],
                       [bytes(m.get_msgbuf()) for _, m in read_tlog(str(tmp_path / f"in{hooked}.tlog"))])
        if hooked:
            assert len(calls) == 2 + 1 + 0      # 19 frames: after 8 and 16; 16: after 8; 1: none
    assert got[True] == got[False] and len(got[True][0]) == 2 * YIELD_FRAMES + 3 + 2 * YIELD_FRAMES + 1
