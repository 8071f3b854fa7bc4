"""A flight-control board that reboots under ``quad-autopilot --profile hardware``: its clock
restarts at 0 without the reset bit of the simulator's lockstep contract.  The board is played
by the test with pymavlink (``board_rig.ScriptedBoard``, HIGHRES_IMU at 100 Hz); what
the autopilot makes of it is read on a ground-station link: the STATUSTEXT, and its flight
clock (``time_boot_ms`` of ATTITUDE) still rising where, before, every sample of the rebooted
board was refused as out of order and the clock stood still.  Every wait has a wall-clock bound.
"""
from __future__ import annotations

import time

import pytest

from tests.ecosystem.board_rig import ScriptedBoard, autopilot_on_a_scripted_board
from tests.integration.flight_helpers import AP

pytestmark = pytest.mark.integration

RESTARTED = "sensor clock restarted: estimator re-initialised"


def _clock_ms(gcs) -> int:
    att = gcs.msg(AP, "ATTITUDE")
    assert att is not None, "no ATTITUDE from the autopilot"
    return att.time_boot_ms


def test_a_board_rebooting_without_the_reset_bit_reinitialises_and_the_clock_keeps_rising(start_process, tmp_path):
    board_port, gcs = autopilot_on_a_scripted_board(start_process, tmp_path, "ARM_AUTO_DISARM 0\n")
    board = ScriptedBoard(board_port, gcs, accept_mode=True)
    try:
        board.clock_us = 10_000_000                      # the board has been up for 10 s
        board.wait_for_companion()
        board.serve(1.5)
        before = _clock_ms(gcs)
        assert before >= 10_000
        assert not gcs.text_seen(RESTARTED)

        mark = time.monotonic()
        board.clock_us = 0                               # it reboots: its clock from 0, no reset bit
        board.serve(1.0)
        texts = [t for _, _, t in gcs.texts]
        assert gcs.text_seen(RESTARTED, AP, since=mark), texts
        assert not gcs.text_seen("simulator restarted", AP), texts
        after = _clock_ms(gcs)
        assert after > before + 600, (before, after)  # about a second of the new clock's samples

        # one stray datagram from long ago afterwards is out of order, not another restart
        mark = time.monotonic()
        board.serve(0.3)
        board.link.mav.highres_imu_send(5_000, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.21, 0.0, 0.43,
                                        0, 0, 0, 25.0, 0x1FF)
        board.serve(0.7)
        assert sum(RESTARTED in t for _, _, t in gcs.texts) == 1, [t for _, _, t in gcs.texts]
        assert _clock_ms(gcs) > after + 600
    finally:
        board.close()
        gcs.close()
