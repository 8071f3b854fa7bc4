"""mavio endpoints: port refusal, client registration and expiry, hostile bytes, tlogs."""

import socket
import struct
import time

import pytest

from mavio.link import LinkError, PortInUseError, open_link, parse_url
from mavio.ports import free_udp_port
from mavio.tlog import TlogWriter, read_tlog


def _recv_types(link, want, timeout=1.0):
    deadline = time.monotonic() + timeout
    got = []
    while time.monotonic() < deadline:
        got += [m.get_type() for m in link.recv(timeout=0.05)]
        if want in got:
            break
    return got


def test_parse_url_forms():
    assert parse_url("udpin:127.0.0.1:14580").kind == "udpin"
    assert parse_url("udpout://127.0.0.1:14550").port == 14550
    assert parse_url("udp:0.0.0.0:5").kind == "udpin"
    assert parse_url("/dev/ttyUSB0,921600").baud == 921600
    ep = parse_url("serial:/dev/ttyACM0:57600")
    assert (ep.device, ep.baud) == ("/dev/ttyACM0", 57600)
    for bad in ("", "udpin:127.0.0.1", "udpin:host:99999", "http://x", "udpout:1.2.3.4:port"):
        with pytest.raises(LinkError):
            parse_url(bad)


def test_taken_port_is_refused_even_against_reuseaddr_peers():
    port = free_udp_port()
    first = open_link(f"udpin:127.0.0.1:{port}", system=1, component=1)
    try:
        with pytest.raises(PortInUseError, match=str(port)):
            open_link(f"udpin:127.0.0.1:{port}", system=1, component=1)
        # pymavlink's own udpin binds with SO_REUSEADDR; it must not share our port either
        rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rogue.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        with pytest.raises(OSError):
            rogue.bind(("127.0.0.1", port))
        rogue.close()
    finally:
        first.close()


def test_udpin_serves_only_clients_that_sent_valid_frames_and_forgets_silent_ones():
    port = free_udp_port()
    server = open_link(f"udpin:127.0.0.1:{port}", system=1, component=1, client_timeout=0.3)
    client = open_link(f"udpout:127.0.0.1:{port}", system=255, component=190)
    garbage = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        garbage.sendto(b"\x00\x01not mavlink", ("127.0.0.1", port))
        client.mav.heartbeat_send(6, 8, 0, 0, 4)
        assert "HEARTBEAT" in _recv_types(server, "HEARTBEAT")
        assert server.live_clients() == [client._sock.getsockname()]
        server.mav.statustext_send(6, b"hello")
        assert "STATUSTEXT" in _recv_types(client, "STATUSTEXT")
        time.sleep(0.4)
        assert server.live_clients() == []
    finally:
        for s in (server, client):
            s.close()
        garbage.close()


def test_single_client_mode_follows_the_latest_sender():
    port = free_udp_port()
    server = open_link(f"udpin:127.0.0.1:{port}", system=200, component=1, max_clients=1)
    a = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    b = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    try:
        a.mav.heartbeat_send(2, 12, 0, 0, 0)
        _recv_types(server, "HEARTBEAT")
        b.mav.heartbeat_send(2, 12, 0, 0, 0)
        _recv_types(server, "HEARTBEAT")
        assert server.live_clients() == [b._sock.getsockname()]
    finally:
        for s in (server, a, b):
            s.close()


def test_hostile_bytes_never_raise_and_are_counted():
    port = free_udp_port()
    server = open_link(f"udpin:127.0.0.1:{port}", system=1, component=1)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        import random

        rnd = random.Random(7)
        for _ in range(300):
            n = rnd.randint(0, 300)
            frame = bytes([0xFD]) + bytes(rnd.getrandbits(8) for _ in range(n))
            raw.sendto(frame, ("127.0.0.1", port))
        time.sleep(0.1)
        for _ in range(20):
            server.recv(timeout=0.01)
        assert server.stats["rx_bad"] > 0
        # and the endpoint still parses a good frame afterwards
        good = open_link(f"udpout:127.0.0.1:{port}", system=255, component=190)
        good.mav.heartbeat_send(6, 8, 0, 0, 4)
        assert "HEARTBEAT" in _recv_types(server, "HEARTBEAT")
        good.close()
    finally:
        server.close()
        raw.close()


def test_tlog_has_every_frame_in_order_with_big_endian_stamps(tmp_path):
    path = tmp_path / "x.tlog"
    port = free_udp_port()
    tlog = TlogWriter(str(path))
    server = open_link(f"udpin:127.0.0.1:{port}", system=1, component=1)
    client = open_link(f"udpout:127.0.0.1:{port}", system=255, component=190, tlog=tlog)
    try:
        for i in range(5):
            client.mav.named_value_float_send(i, b"n", float(i))
        time.sleep(0.05)
        server.recv()
        server.mav.heartbeat_send(2, 12, 0, 0, 0)
        _recv_types(client, "HEARTBEAT")
    finally:
        tlog.close()
        server.close()
        client.close()
    data = path.read_bytes()
    (stamp,) = struct.unpack(">Q", data[:8])
    assert abs(stamp / 1e6 - time.time()) < 60
    msgs = [m for _, m in read_tlog(str(path))]
    assert [m.get_type() for m in msgs] == ["NAMED_VALUE_FLOAT"] * 5 + ["HEARTBEAT"]
    assert [m.value for m in msgs[:5]] == [0.0, 1.0, 2.0, 3.0, 4.0]
