"""mavio's serial endpoint when the device goes away (a USB adapter unplugged) and comes back.

The device is a pseudo-terminal behind a symlink, as udev's /dev/serial/by-id names a USB
adapter: closing the pty's master is the unplug (the slave then reads EIO while select calls
it readable), a new pty behind the same name is the adapter plugged in again.
"""
from __future__ import annotations

import os
import select
import time
import tty

from mavio.link import mavlink, open_link


def _pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


def _heartbeat(peer) -> bytes:
    return peer.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(peer)


def test_a_lost_serial_device_is_closed_reported_and_reopened_without_spinning(tmp_path):
    master, slave, path = _pty()
    device = tmp_path / "ttyUSB0"
    device.symlink_to(path)
    said: list[str] = []
    link = open_link(f"serial:{device}:921600", system=1, component=191, report=said.append)
    peer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    fds = [master, slave]
    try:
        os.write(master, _heartbeat(peer))
        got, deadline = [], time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            got = link.recv(0.05)
        assert [m.get_type() for m in got] == ["HEARTBEAT"]

        # unplugged: the device reads EIO; the link closes it and says so, once
        os.close(master)
        fds.remove(master)
        device.unlink()                  # and its name is gone, as udev removes it
        deadline = time.monotonic() + 2.0
        while link.stats["lost"] == 0 and time.monotonic() < deadline:
            link.recv(0.05)
        assert link.stats["lost"] == 1 and link.fileno() == -1 and not link.has_peer
        assert len(said) == 1 and "lost" in said[0] and str(device) in said[0]
        # while it is away: a receive waits its timeout (no busy loop on a dead fd), a send is
        # dropped and counted, and the failed reopening backs off instead of retrying each call
        start, calls = time.monotonic(), 0
        while time.monotonic() - start < 1.2:
            assert link.recv(0.1) == []
            link.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            calls += 1
        assert calls <= 13 and link.stats["tx_errors"] >= calls and link.stats["reopened"] == 0

        # plugged in again under the same name: reopened on a later receive, frames flow both ways
        master, slave2, path2 = _pty()
        fds += [master, slave2]
        device.symlink_to(path2)
        deadline = time.monotonic() + 8.0          # at most one back-off step (<= 5 s) away
        while link.stats["reopened"] == 0 and time.monotonic() < deadline:
            link.recv(0.05)
        assert link.stats["reopened"] == 1 and link.fileno() >= 0 and said[-1].endswith("reopened")
        os.write(master, _heartbeat(peer))
        got, deadline = [], time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            got = link.recv(0.05)
        assert [m.get_type() for m in got] == ["HEARTBEAT"]
        link.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert select.select([master], [], [], 2.0)[0]
        msgs = mavlink.MAVLink(None).parse_buffer(os.read(master, 4096))
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"] and msgs[0].get_srcComponent() == 191
    finally:
        link.close()
        for fd in fds:
            os.close(fd)
