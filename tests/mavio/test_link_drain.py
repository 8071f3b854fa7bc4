"""mavio.link's UDP drain: one ``recv()`` returns every datagram that has arrived (in order,
foreign ones skipped and counted without ending the drain), stops without a failing second
``recvfrom`` once the socket is empty, and a datagram that arrives after the call stays
readable for the next one."""

import select
import socket
import time

from mavio.link import mavlink, open_link


def _heartbeat(mav, custom_mode: int) -> bytes:
    return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, custom_mode, 0).pack(mav)


def _wait_readable(link, timeout: float = 1.0) -> None:
    """Until the kernel holds what was sent (loopback delivery is immediate, but be sure)."""
    assert select.select([link.fileno()], [], [], timeout)[0]
    time.sleep(0.01)


def test_one_recv_returns_every_queued_datagram_in_order_and_skips_foreign_ones():
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    link = open_link(f"udpout:127.0.0.1:{peer.getsockname()[1]}", system=1, component=1)
    try:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        addr = link._sock.getsockname()
        for k in range(3):
            peer.sendto(_heartbeat(mav, k), addr)
        # a connected udpout: the kernel drops the stranger's datagram before it is queued
        stranger.sendto(_heartbeat(mav, 99), addr)
        peer.sendto(_heartbeat(mav, 3) + _heartbeat(mav, 4), addr)   # two frames, one datagram
        _wait_readable(link)
        got = [m.custom_mode for m in link.recv()]
        assert got == [0, 1, 2, 3, 4]
        assert link.stats["rx_frames"] == 5
        assert link.recv() == []            # drained
        peer.sendto(_heartbeat(mav, 5), addr)
        _wait_readable(link)
        assert [m.custom_mode for m in link.recv()] == [5]   # a later datagram: the next call
    finally:
        link.close()
        peer.close()
        stranger.close()


def test_udpin_drain_counts_a_foreign_sender_between_the_peers_datagrams_and_goes_on():
    server = open_link("udpin:127.0.0.1:0", system=1, component=1, max_clients=1, takeover_after=5.0)
    port = server._sock.getsockname()[1]
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b.bind(("127.0.0.1", 0))
    try:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        a.sendto(_heartbeat(mav, 1), ("127.0.0.1", port))
        _wait_readable(server)
        assert [m.custom_mode for m in server.recv()] == [1]     # a is the live peer now
        a.sendto(_heartbeat(mav, 2), ("127.0.0.1", port))
        b.sendto(_heartbeat(mav, 50), ("127.0.0.1", port))      # not while a is live
        b.sendto(b"\x00garbage", ("127.0.0.1", port))
        a.sendto(_heartbeat(mav, 3), ("127.0.0.1", port))
        _wait_readable(server)
        assert [m.custom_mode for m in server.recv()] == [2, 3]
        assert server.stats["rx_foreign"] == 2
        assert server.live_clients() == [a.getsockname()]
        assert server.recv() == []
    finally:
        server.close()
        a.close()
        b.close()


def test_a_closed_peer_port_is_reported_without_raising_and_the_link_goes_on():
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    port = peer.getsockname()[1]
    peer.close()                             # nobody listens: the send draws a port unreachable
    link = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    try:
        link.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        time.sleep(0.02)
        assert link.recv() == []             # the queued error is read, not raised
        assert link.recv(timeout=0.01) == []
    finally:
        link.close()
