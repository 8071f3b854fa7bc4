"""Lockstep (the sitl profile): the telemetry due after a sample is built in the next wait for
the simulator (SpinWait's work), not after the sample's send, and held there: a later wait sends
what is held in one datagram once its oldest has waited TX_HOLD_WALL_S of wall time (at the latest
TX_HOLD_SAMPLES samples, or 2 x TX_HOLD_WALL_S, later), and before a ground station's request is
answered; what a wait leaves (the next sample was there first) is built before that sample is read. Over
loopback UDP, the ground station gets the very frames, byte for byte and in the same order
(among them replies to its requests), that an autopilot sending its telemetry at once writes:
nothing lost, nothing reordered, the values of the state after each sample; frames due together
in one datagram."""
import os
import random
import select
import socket
import threading

import time

from autopilot.app import DEFAULT_SPIN_US, TX_HOLD_SAMPLES, TX_HOLD_WALL_S, Autopilot
from autopilot.params import ParamTable
from mavio.link import mavlink
from mavio.spin import SpinWait
from tests.integration.conftest import free_udp_ports

G = 9.80665


def _samples(n, seed=11):
    rng = random.Random(seed)
    enc = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    for k in range(n):
        m = mavlink.MAVLink_hil_sensor_message(
            1_000_000 + 4000 * k, rng.gauss(0, 0.05), rng.gauss(0, 0.05), -G + rng.gauss(0, 0.05),
            rng.gauss(0, 0.003), rng.gauss(0, 0.003), rng.gauss(0, 0.003), 0.2, 0.0, 0.43, 1013.0, 0.0, 0.0,
            20.0, 0x1FFF)
        yield m.pack(enc)


def _types(datagrams):
    """The message types of the datagrams' frames, in order (a sample's telemetry shares one)."""
    parser = mavlink.MAVLink(None)
    out = []
    for d in datagrams:
        out += [m.get_type() for m in parser.parse_buffer(d) or []]
    return out


def _recv_all(sock):
    out = []
    while True:
        try:
            out.append(sock.recv(4096))
        except BlockingIOError:
            return out


class _Rig:
    """One autopilot, a simulator socket and a ground-station socket on loopback."""

    def __init__(self, in_wait: bool):
        sim_port, gcs_port = free_udp_ports(2)
        self.sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim.bind(("127.0.0.1", sim_port))
        self.sim.setblocking(False)
        self.ap = Autopilot(ParamTable(), sim_url=f"udpout:127.0.0.1:{sim_port}",
                            gcs_urls=(f"udpin:127.0.0.1:{gcs_port}",), log=None, spin_us=DEFAULT_SPIN_US)
        assert self.ap._tx_in_wait       # the sitl profile's with its spin (the program's default)
        self.ap._tx_in_wait = in_wait    # False: the reference, sent at once after the sample
        with socket.socket(fileno=os.dup(self.ap.sim.link.fileno())) as s:
            self.ap_addr = s.getsockname()
        self.gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs.connect(("127.0.0.1", gcs_port))
        self.gcs.setblocking(False)
        self.gcs_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.gcs.send(self.gcs_mav.heartbeat_encode(6, 8, 0, 0, 0).pack(self.gcs_mav))
        self.ap.step(0.05)               # the ground station registered as a client
        self.frames = []

    def request(self, k):
        m = self.gcs_mav.param_request_read_encode(1, 1, b"SR_ATTITUDE", -1) if k % 2 else \
            self.gcs_mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                             mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        self.gcs.send(m.pack(self.gcs_mav))

    def collect(self):
        self.frames += _recv_all(self.gcs)
        _recv_all(self.sim)

    def close(self):
        self.ap.close()
        self.sim.close()
        self.gcs.close()


def test_telemetry_in_the_wait_is_what_the_immediate_path_sends():
    rigs = [_Rig(in_wait=True), _Rig(in_wait=False)]
    waiting, reference = rigs
    try:
        ap = waiting.ap
        fds = [ap.sim.link.fileno()] + [link.fileno() for link in ap.gcs_links]
        # a wait whose work is never stopped by a loaded machine's yield: the test's cases are its own
        ap.spinner = SpinWait(fds, max_spin_s=ap.spin_s, shared_s=1.0)
        rng = random.Random(4)
        idle_waits = 0
        held = []
        for k, frame in enumerate(_samples(600)):
            late = rng.random() < 0.6     # the sample comes after the wait's work (else: before it)
            if late and k > 0:
                ap.step(0.003)            # the wait: its work sends the telemetry, then times out
                idle_waits += 1
            for rig in rigs:
                if k % 37 == 5:
                    rig.request(k)
                rig.sim.sendto(frame, rig.ap_addr)
                rig.ap.step(0.05)
                rig.collect()
            held.append(ap._tx_held)
        for rig in rigs:
            rig.ap.step(0.003)
            rig.collect()
        steps = ap.spinner.stats["steps"]
        assert b"".join(waiting.frames) == b"".join(reference.frames)
        assert len(waiting.frames) < len(reference.frames)      # held: several samples' frames a datagram
        assert 2 <= max(held) <= TX_HOLD_SAMPLES
        types = _types(reference.frames)
        assert len(types) > len(reference.frames)     # frames due together went out together
        assert types.count("ATTITUDE") > 100 and types.count("LOCAL_POSITION_NED") > 60
        assert types.count("PARAM_VALUE") >= 5 and types.count("AUTOPILOT_VERSION") >= 5
        assert types.count("GLOBAL_POSITION_INT") >= 8 and types.count("ESTIMATOR_STATUS") >= 8
        # both ways were taken: sent in the wait, and built before a sample that came first
        assert steps > 100 and idle_waits > 300
        assert ap.counters["samples"] == reference.ap.counters["samples"] == 600
    finally:
        for rig in rigs:
            rig.close()


def test_pending_telemetry_goes_out_on_close():
    rig = _Rig(in_wait=True)
    try:
        frame = next(_samples(1))
        rig.sim.sendto(frame, rig.ap_addr)
        rig.ap.step(0.05)
        assert rig.ap._tx_due           # the sample's telemetry waits for the next wait
        rig.ap.close()
        rig.collect()
        types = _types(rig.frames)
        assert "ATTITUDE" in types and not rig.ap._tx_due
    finally:
        rig.sim.close()
        rig.gcs.close()


def _lockstep_peer(rig, frames, gap_s=0.0002):
    """A simulator in lockstep: each sample sent once the previous one's command came back, after
    ``gap_s`` of its own work (so the autopilot's wait spins and works meanwhile)."""
    def run():
        for f in frames:
            rig.sim.sendto(f, rig.ap_addr)
            if not select.select([rig.sim], [], [], 1.0)[0]:
                return
            _recv_all(rig.sim)
            t = time.perf_counter() + gap_s
            while time.perf_counter() < t:
                pass
    return threading.Thread(target=run, daemon=True)


def test_held_telemetry_goes_in_few_datagrams_and_within_its_wall_bound():
    """A lockstep peer: the samples' telemetry is built and held in the autopilot's waits and goes
    out in far fewer datagrams than the immediate path sends, the same frames byte for byte; what
    is held when the samples stop goes out once it is TX_HOLD_WALL_S old."""
    frames = list(_samples(400, seed=5))
    rigs = [_Rig(in_wait=True), _Rig(in_wait=False)]
    waiting, reference = rigs
    try:
        ap = waiting.ap
        fds = [ap.sim.link.fileno()] + [link.fileno() for link in ap.gcs_links]
        ap.spinner = SpinWait(fds, max_spin_s=ap.spin_s, shared_s=1.0)
        for rig in rigs:
            peer = _lockstep_peer(rig, frames)
            peer.start()
            while peer.is_alive():
                rig.ap.step(0.05)
            peer.join()
        waiting.frames = _recv_all(waiting.gcs)
        sent_before = len(waiting.frames)
        t0 = time.monotonic()
        while ap._tx_built and time.monotonic() - t0 < 1.0:
            ap.step(0.002)                    # the waits send it once it is old enough
        waited = time.monotonic() - t0
        for rig in rigs:
            rig.ap.step(0.002)
            rig.collect()
        assert not ap._tx_built and waited < 0.5
        assert b"".join(waiting.frames) == b"".join(reference.frames)
        assert waiting.ap.counters["samples"] == reference.ap.counters["samples"] == len(frames)
        assert sent_before < len(reference.frames) / 3, (sent_before, len(reference.frames))
        assert TX_HOLD_WALL_S <= 0.02          # a live display sees it at most ~20 ms late
    finally:
        for rig in rigs:
            rig.close()


def test_the_hold_from_the_environment(monkeypatch):
    from autopilot import app

    monkeypatch.setenv(app.TX_HOLD_ENV, "0")         # the earlier rule: sent by the next wait, 4 samples
    assert app._tx_hold_s() == 0.0
    monkeypatch.setenv(app.TX_HOLD_ENV, "25")
    assert app._tx_hold_s() == 0.025
    for bad in ("soon", "-1", "500"):
        monkeypatch.setenv(app.TX_HOLD_ENV, bad)
        assert app._tx_hold_s() == TX_HOLD_WALL_S
    monkeypatch.setenv(app.TX_HOLD_ENV, "0")
    rig = _Rig(in_wait=True)
    try:
        assert rig.ap._tx_hold_s == 0.0 and rig.ap._tx_hold_samples == 4
    finally:
        rig.close()
