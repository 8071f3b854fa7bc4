"""mavio's serial endpoint on a pseudo-terminal: frames both ways, and a peer that stops reading
never blocks the writer (the bytes that do not fit are dropped and counted, as a UART drops
them) -- so a program on a serial link always answers SIGTERM."""
from __future__ import annotations

import os
import time
import tty

from mavio.link import mavlink, open_link


def test_serial_link_over_a_pty_carries_frames_and_never_blocks_on_a_stalled_peer():
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    link = open_link(f"serial:{path}:921600", system=1, component=191)
    peer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        # board -> us: a frame written into the master is parsed from the serial link
        hb = peer.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        os.write(master, hb.pack(peer))
        got = []
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            got = link.recv(0.05)
        assert [m.get_type() for m in got] == ["HEARTBEAT"] and got[0].get_srcComponent() == 1
        # us -> board: frames come out of the master whole
        link.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        data = os.read(master, 4096)
        msgs = mavlink.MAVLink(None).parse_buffer(data)
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"] and msgs[0].get_srcComponent() == 191
        # nobody reads the master any more: 2 MB of setpoints must neither block nor raise
        start = time.monotonic()
        for _ in range(40_000):
            link.mav.set_attitude_target_send(0, 1, 1, 7, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.5)
        assert time.monotonic() - start < 10.0
        assert link.stats["tx_errors"] > 0 and link.stats["tx_frames"] == 40_001
    finally:
        link.close()
        os.close(master)
        os.close(slave)
