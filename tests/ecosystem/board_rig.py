"""A flight-control board played by a test with pymavlink, and an autopilot started on it
(``quad-autopilot --profile hardware``): shared by test_board.py and test_board_reboot.py."""
from __future__ import annotations

import time

from mavio.link import mavlink, open_link
from tests.integration.conftest import autopilot_command, free_udp_ports, wait_for_peer
from tests.integration.flight_helpers import Station

class ScriptedBoard:
    """A PX4 board played by the test with pymavlink, at rest: HEARTBEAT at 5 Hz with its mode
    and armed state, HIGHRES_IMU at 100 Hz, COMMAND_ACK for every command (mode changes refused
    unless ``accept_mode``); everything the autopilot sends is kept in ``got``."""

    def __init__(self, port: int, gcs: Station, *, accept_mode: bool):
        # clock_us: the board's clock (HIGHRES_IMU time_usec), set by a test to play an up-time or a reboot
        self.link = open_link(f"udpin:127.0.0.1:{port}", system=1, component=1, max_clients=1)
        self.gcs = gcs
        self.accept_mode = accept_mode
        self.mode = 1 << 16          # MANUAL
        self.armed = False
        self.got = []
        self.clock_us = 0
        self._next_hb = 0.0
        self._next_imu = 0.0

    def wait_for_companion(self, timeout: float = 15.0) -> None:
        wait_for_peer(self.link, timeout)      # the autopilot speaks first on the board link

    def heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.link.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, self.mode,
                                     mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY)

    def serve(self, duration: float) -> None:
        end = time.monotonic() + duration
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= self._next_hb:
                self._next_hb = now + 0.2
                self.heartbeat()
            if now >= self._next_imu:
                self._next_imu = now + 0.01
                self.clock_us += 10_000
                self.link.mav.highres_imu_send(self.clock_us, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.21, 0.0, 0.43,
                                               0, 0, 0, 25.0, 0x1FF)
            for m in self.link.recv(0.005):
                self.got.append(m)
                if m.get_type() == "COMMAND_LONG":
                    result = mavlink.MAV_RESULT_ACCEPTED
                    if m.command == mavlink.MAV_CMD_DO_SET_MODE:
                        if self.accept_mode:
                            self.mode = int(m.param2) << 16
                        else:
                            result = mavlink.MAV_RESULT_DENIED
                    elif m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                        self.armed = m.param1 == 1.0
                    self.link.mav.command_ack_send(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
            self.gcs.pump(0.0)

    def commands(self, command: int) -> list:
        return [m for m in self.got if m.get_type() == "COMMAND_LONG" and m.command == command]

    def close(self) -> None:
        self.link.close()


def autopilot_on_a_scripted_board(start_process, tmp_path, params: str):
    board_port, gcs_port = free_udp_ports(2)
    pfile = tmp_path / "hw.parm"
    pfile.write_text(params)
    start_process(autopilot_command(board_port, gcs_port, "--profile", "hardware", "--params", str(pfile)),
                  name="quad-autopilot-hw")
    return board_port, Station(f"udpout:127.0.0.1:{gcs_port}")
