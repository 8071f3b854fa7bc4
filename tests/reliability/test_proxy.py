"""The fault-injection proxy: its loss, delay, jitter, duplication and reordering statistics,
per direction, measured by real sockets on both sides; and the ``quad-proxy`` command.

Statistical bounds are 4.5 binomial standard deviations (a false failure about once in
150,000 runs); the draws are seeded, so a run is reproducible anyway.
"""
import json
import math
import signal
import socket
import struct
import subprocess
import threading
import time

import pytest

from mavio.link import open_link
from mavio.proxy import FaultProxy, Faults, parse_faults

from tests.integration.conftest import console_command, free_udp_ports

pytestmark = pytest.mark.timeout(60)

_STAMP = struct.Struct("<Id")   # sequence number, send time (monotonic)


class Endpoints:
    """A server socket behind the proxy (echoing when asked) and a client socket in front."""

    def __init__(self, up=None, down=None, seed=1, echo=False, **kw):
        self.server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # the statistics are the proxy's: our own sockets must not drop on a busy machine
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.server.bind(("127.0.0.1", 0))
        self.server.settimeout(0.2)
        port, = free_udp_ports(1)
        self.proxy = FaultProxy(("127.0.0.1", port), self.server.getsockname(), up=up, down=down, seed=seed,
                                **kw).start()
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)   # replies wait until drained
        self.client.bind(("127.0.0.1", 0))
        self.client.settimeout(0.2)
        self.address = self.proxy.address
        self.at_server: list[tuple[int, float, float]] = []   # (seq, sent, arrived)
        self.at_client: list[tuple[int, float, float]] = []
        self.server_peers = set()
        self._echo = echo
        self._stop = False
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self):
        while not self._stop:
            try:
                data, addr = self.server.recvfrom(2048)
            except (socket.timeout, OSError):
                continue
            now = time.monotonic()
            seq, sent = _STAMP.unpack_from(data)
            self.at_server.append((seq, sent, now))
            self.server_peers.add(addr)
            if self._echo:
                self.server.sendto(_STAMP.pack(seq, now), addr)

    def send(self, count: int, spacing: float) -> None:
        """``count`` datagrams, one per ``spacing`` s on average (sleeping, so that the proxy's
        thread in this process gets the interpreter)."""
        t_next = time.monotonic()
        for seq in range(count):
            delay = t_next - time.monotonic()
            if delay > 0.001 or (delay > 0 and spacing >= 0.001):
                time.sleep(delay)
            self.client.sendto(_STAMP.pack(seq, time.monotonic()), self.address)
            t_next += spacing

    def drain_client(self, quiet: float = 0.15) -> None:
        self.client.settimeout(quiet)
        while True:
            try:
                data = self.client.recv(2048)
            except (socket.timeout, OSError):
                return
            seq, sent = _STAMP.unpack_from(data)
            self.at_client.append((seq, sent, time.monotonic()))

    def settle(self, quiet: float = 0.15) -> None:
        n = -1
        while n != len(self.at_server):
            n = len(self.at_server)
            time.sleep(quiet)

    def close(self):
        self._stop = True
        self._thread.join(1.0)
        self.proxy.close()
        self.server.close()
        self.client.close()


@pytest.fixture
def endpoints():
    made = []

    def make(**kw):
        e = Endpoints(**kw)
        made.append(e)
        return e

    yield make
    for e in made:
        e.close()


def _within(observed: int, n: int, p: float, sigmas: float = 4.5) -> bool:
    sd = math.sqrt(n * p * (1 - p))
    return abs(observed - n * p) <= sigmas * sd + 1


def test_loss_drops_the_configured_fraction_and_counts_it(endpoints):
    e = endpoints(up=Faults(loss=0.1), seed=3)
    n = 2000
    e.send(n, 0.0002)
    e.settle()
    got = len(e.at_server)
    st = e.proxy.stats()["up"]
    assert st["received"] == n
    assert st["dropped"] + st["delivered"] == n and st["delivered"] == got
    assert _within(n - got, n, 0.1), f"lost {n - got} of {n}"
    # no reordering without reorder, no duplicates without duplicate
    seqs = [s for s, _, _ in e.at_server]
    assert seqs == sorted(set(seqs))


def test_delay_and_jitter_bound_the_latency_and_keep_the_order(endpoints):
    delay, jitter = 0.010, 0.010
    e = endpoints(up=Faults(delay=delay, jitter=jitter), seed=4)
    # spaced wider than the jitter: each datagram's latency is its own draw (no FIFO queueing)
    e.send(100, 0.011)
    e.settle()
    lat = sorted(arr - sent for _, sent, arr in e.at_server)
    assert len(lat) == 100
    median = lat[len(lat) // 2]
    print(f"latency min {lat[0] * 1e3:.2f} median {median * 1e3:.2f} p95 {lat[int(0.95 * len(lat))] * 1e3:.2f} ms")
    # Never early (a bound the machine's load cannot blur); late only by the scheduling slack
    # of a shared 2-core host, which a loaded CI runner stretches to ~10 ms: the upper bounds
    # still catch a delay applied twice (median 30 ms) or a jitter that is not uniform.
    slack = 0.010
    assert lat[0] >= delay - 0.0005
    assert delay + jitter / 2 - 0.002 <= median <= delay + jitter / 2 + slack   # uniform on [delay, delay + jitter]
    # the 80th percentile, not the 95th: one host stall of ~60 ms delays the five or six datagrams
    # it covers (p95 30-56 ms in 5-7 of 22 runs while benchmarks loaded the machine)
    assert lat[int(0.8 * len(lat))] <= delay + 0.8 * jitter + slack
    assert lat[int(0.9 * len(lat))] - lat[int(0.1 * len(lat))] > 0.5 * jitter   # it does spread
    # dense traffic: jitter queues (first in, first out) but never reorders
    e2 = endpoints(up=Faults(jitter=0.02), seed=5)
    e2.send(600, 0.0005)
    e2.settle()
    seqs = [s for s, _, _ in e2.at_server]
    assert seqs == list(range(600))
    # most datagrams within the jitter (a single host stall of 60-80 ms, seen on a loaded clean-clone
    # run, delays the ~100 datagrams queued behind it: no statement about the proxy, so not the max)
    dense = sorted(arr - sent for _, sent, arr in e2.at_server)
    assert dense[int(0.75 * len(dense))] <= 0.02 + 2 * slack


def test_duplication_and_reordering_fractions(endpoints):
    n = 2000
    e = endpoints(up=Faults(duplicate=0.2), seed=6)
    e.send(n, 0.0002)
    e.settle()
    seqs = [s for s, _, _ in e.at_server]
    dups = len(seqs) - len(set(seqs))
    assert set(seqs) == set(range(n))
    assert dups == e.proxy.stats()["up"]["duplicated"]
    assert _within(dups, n, 0.2), dups

    r = endpoints(up=Faults(reorder=0.1), seed=7)
    r.send(n, 0.0002)
    r.settle()
    seqs = [s for s, _, _ in r.at_server]
    assert sorted(seqs) == list(range(n))
    late = sum(1 for a, b in zip(seqs, seqs[1:]) if a > b)       # each held datagram comes after its successor
    held = r.proxy.stats()["up"]["reordered"]
    assert 0 <= held - late <= 2     # ... unless none came within REORDER_HOLD_S (the last one, a pause)
    # one datagram is held at a time: the fraction is p / (1 + p)
    assert _within(held, n, 0.1 / 1.1), held


def test_directions_are_independent_and_replies_reach_their_client(endpoints):
    e = endpoints(up=Faults(), down=Faults(loss=0.3), seed=8, echo=True)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.settimeout(0.3)
    try:
        n = 1500
        e.send(n, 0.0003)
        other.sendto(_STAMP.pack(99999, time.monotonic()), e.address)
        e.settle()
        e.drain_client()
        assert len(e.at_server) == n + 1                       # nothing lost upward
        back = [s for s, _, _ in e.at_client]
        assert 99999 not in back and len(back) == len(set(back))
        assert _within(n - len(back), n, 0.3), len(back)
        assert other.recv(2048)[:4] == struct.pack("<I", 99999)   # the other client got its own reply
        assert len(e.server_peers) == 2                        # one upstream address per client
        st = e.proxy.stats()
        assert st["clients"] == 2 and st["down"]["dropped"] == n - len(back)
        # faults change while running
        e.proxy.set_faults(down=Faults())
        e.at_client.clear()
        e.send(200, 0.0003)
        e.drain_client()
        assert len(e.at_client) >= 200        # the first sends' replies may still trail in
    finally:
        other.close()


def test_parse_faults_units_and_refusals():
    f = parse_faults("loss=5%,jitter=20ms,delay=0.1s")
    assert f == Faults(loss=0.05, jitter=0.02, delay=0.1)
    assert parse_faults("loss=0.3", f) == Faults(loss=0.3, jitter=0.02, delay=0.1)
    for bad in ("loss=1.5", "jitter=-1", "delay=nan", "speed=3", "loss"):
        with pytest.raises(ValueError):
            parse_faults(bad)
    with pytest.raises(ValueError):
        FaultProxy(("10.1.2.3", 9), ("127.0.0.1", 9))          # loopback only by default


def test_quad_proxy_command_counts_mavlink_changes_faults_on_stdin_and_stops_on_sigterm():
    server_port, proxy_port = free_udp_ports(2)
    server = open_link(f"udpin:127.0.0.1:{server_port}", system=200, component=1)
    client = open_link(f"udpout:127.0.0.1:{proxy_port}", system=1, component=1)
    proc = subprocess.Popen(console_command("quad-proxy", "mavio.proxy")
                            + ["--listen", f"127.0.0.1:{proxy_port}", "--upstream", f"127.0.0.1:{server_port}",
                               "--both", "loss=1", "--mavlink", "--seed", "2"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and proc.poll() is None and not _stderr_has(proc, "quad-proxy:"):
            time.sleep(0.02)
        for _ in range(3):
            client.mav.heartbeat_send(2, 12, 0, 0, 0)
        assert server.recv(0.3) == []                              # loss=1: nothing passes
        proc.stdin.write("set both loss=0\n")
        proc.stdin.flush()
        answer = json.loads(proc.stdout.readline())
        assert answer["ok"] and answer["up"]["loss"] == 0.0
        for i in range(10):
            client.mav.hil_actuator_controls_send(1000 * (i + 1), [0.5] * 16, 0, 1)
        got = []
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline and len(got) < 10:
            got += [m for m in server.recv(0.05) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        assert [m.time_usec for m in got] == [1000 * (i + 1) for i in range(10)]
        start = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=5)
        assert time.monotonic() - start < 2.0 and proc.returncode == 0
        stats = json.loads(out.strip().splitlines()[-1])
        assert stats["up"]["types"]["HIL_ACTUATOR_CONTROLS"] == {"count": 10, "time_usec": 10000}
        assert stats["up"]["sources"]["HIL_ACTUATOR_CONTROLS/1"] == 10
        assert stats["up"]["dropped"] >= 1 and stats["up"]["delivered"] >= 10
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        server.close()
        client.close()
    bad = subprocess.run(console_command("quad-proxy", "mavio.proxy") + ["--listen", "x", "--upstream", "1"],
                         capture_output=True, text=True, timeout=20)
    assert bad.returncode == 2 and "HOST:PORT" in bad.stderr


def _stderr_has(proc, text):
    # the banner is written once at start; peek without blocking
    import select
    r, _, _ = select.select([proc.stderr], [], [], 0)
    if r:
        line = proc.stderr.readline()
        return text in line
    return False
