"""mavio's guards against strangers: a udpout endpoint reads its peer only, and a single-client
udpin endpoint with ``takeover_after`` keeps a live peer's stream from any other sender."""
import socket
import time

from mavio.link import mavlink, open_link

from tests.integration.conftest import free_udp_ports


def _types(link, timeout=0.3):
    out, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        out += [m.get_type() for m in link.recv(timeout=0.02)]
    return out


def test_udpout_reads_only_its_destination():
    port, = free_udp_ports(1)
    server = open_link(f"udpin:127.0.0.1:{port}", system=200, component=1)
    client = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        client.mav.heartbeat_send(2, 12, 0, 0, 0)
        assert "HEARTBEAT" in _types(server)
        # a stranger aims valid frames (a fake sensor sample, a heartbeat) at the client's own port
        mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
        for msg in (mav.hil_sensor_encode(4000, 0, 0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 0, 0, 0, 20, 0x1FF),
                    mav.heartbeat_encode(2, 12, 0, 0, 0)):
            stranger.sendto(msg.pack(mav), client._sock.getsockname())
        server.mav.statustext_send(6, b"from the server")
        assert _types(client) == ["STATUSTEXT"]
        assert client.stats["rx_frames"] == 1      # (the connected socket: the kernel dropped them)
    finally:
        for link in (server, client):
            link.close()
        stranger.close()


def test_single_client_link_is_not_taken_while_its_peer_is_live():
    port, = free_udp_ports(1)
    server = open_link(f"udpin:127.0.0.1:{port}", system=200, component=1, max_clients=1, takeover_after=0.3)
    peer = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    other = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    try:
        peer.mav.heartbeat_send(2, 12, 0, 0, 0)
        assert _types(server, 0.1) == ["HEARTBEAT"]
        for _ in range(5):
            other.mav.heartbeat_send(2, 12, 0, 0, 0)
            peer.mav.heartbeat_send(2, 12, 0, 0, 0)
            time.sleep(0.02)
        assert _types(server, 0.1) == ["HEARTBEAT"] * 5            # the peer's only
        assert server.stats["rx_foreign"] == 5
        assert server.live_clients() == [peer._sock.getsockname()]
        time.sleep(0.35)                                            # the peer fell silent
        other.mav.heartbeat_send(2, 12, 0, 0, 0)
        assert _types(server, 0.1) == ["HEARTBEAT"]
        assert server.live_clients() == [other._sock.getsockname()]   # a restarted peer takes over
    finally:
        for link in (server, peer, other):
            link.close()


def test_udpout_to_a_peer_that_is_not_up_yet_reaches_it_once_it_is():
    """A connected socket reports the peer's "port unreachable" on the next send, which then
    fails; the link sends again, so the first heartbeat after the peer comes up arrives."""
    port, = free_udp_ports(1)
    client = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    try:
        for _ in range(3):
            client.mav.heartbeat_send(2, 12, 0, 0, 0)      # nobody there: ICMP errors
            time.sleep(0.01)
        server = open_link(f"udpin:127.0.0.1:{port}", system=200, component=1)
        try:
            client.mav.heartbeat_send(2, 12, 0, 0, 0)
            assert _types(server, 0.2) == ["HEARTBEAT"]
        finally:
            server.close()
    finally:
        client.close()
