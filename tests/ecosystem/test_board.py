"""The hardware path end to end: ``quad-sitl --board`` plays a flight-control board and
``quad-autopilot --profile hardware`` flies it with SET_ATTITUDE_TARGET.

* PX4 over a serial link: a pseudo-terminal pair (SITL <-> pty <-> relay <-> pty <-> autopilot,
  the relay playing the cable), a board whose heading is 20 degrees off ours (so the setpoints
  must be re-expressed in its frame), a take-off and a short hover checked against ground
  truth; then the autopilot dies and the board refuses the setpoints that stopped: its
  COM_OF_LOSS_T failsafe descends, lands and disarms.
* ArduPilot Copter over UDP in GUIDED_NOGPS, with body-rate setpoints (OFFB_MODE 1): it
  engages, hovers, and after GUID_TIMEOUT without setpoints levels off and holds its height.
* TRACK on the hardware path: the SITL's camera plays quad-camera (``--camera-out``), a board
  30 degrees off in heading, a moving target followed within 0.2 m RMS.
* A board that refuses the mode change (the test plays it with pymavlink): the autopilot asks
  for the stream rates it needs, streams level zero-thrust setpoints while disarmed, says what
  the board refused and disarms after OFFB_ENGAGE_TMO.
* A board a pilot takes over (played the same way): announced and not fought, setpoints kept
  live, followed again when switched back; its own disarm disarms the autopilot.

Free-running (a board does not lockstep) at 2x real time; every wait has a wall-clock bound.
"""
from __future__ import annotations

import errno
import math
import os
import select
import threading
import time
import tty

import pytest

from autopilot.control import quat_to_euler
from mavio.link import mavlink
from tests.ecosystem.board_rig import ScriptedBoard, autopilot_on_a_scripted_board
from tests.integration.conftest import console_command, free_udp_ports
from tests.integration.flight_helpers import (AP, FORCE, HOLD, SIM, TARGET, TRACK, FlyingStack, Station,
                                              circle_through_origin, upload_target_path)

pytestmark = pytest.mark.integration

SITL = console_command("quad-sitl", "sitl.app")
AUTOPILOT = console_command("quad-autopilot", "autopilot.app")
SPEED = 2.0


class PtyCable:
    """Two pseudo-terminal pairs joined master to master by a thread: each program opens one
    slave as its serial device.  Bytes that a side cannot take (its reader stopped) are dropped
    and counted, as a UART drops them; nothing here ever blocks."""

    def __init__(self):
        self.ma, self.sa = os.openpty()
        self.mb, self.sb = os.openpty()
        for fd in (self.sa, self.sb):
            tty.setraw(fd)          # no echo, no line discipline before a program opens it
        for fd in (self.ma, self.mb):
            os.set_blocking(fd, False)
        self.path_a, self.path_b = os.ttyname(self.sa), os.ttyname(self.sb)
        self.bytes = {"a->b": 0, "b->a": 0, "dropped": 0}
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pairs = ((self.ma, self.mb, "a->b"), (self.mb, self.ma, "b->a"))
        while not self._stop:
            try:
                readable, _, _ = select.select([self.ma, self.mb], [], [], 0.05)
            except (OSError, ValueError):
                return
            for src, dst, key in pairs:
                if src not in readable:
                    continue
                try:
                    data = os.read(src, 65536)
                except OSError:
                    continue
                try:
                    n = os.write(dst, data)
                    self.bytes[key] += n
                    self.bytes["dropped"] += len(data) - n
                except OSError as exc:
                    if exc.errno not in (errno.EAGAIN, errno.EIO):
                        raise
                    self.bytes["dropped"] += len(data)

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        for fd in (self.ma, self.sa, self.mb, self.sb):
            try:
                os.close(fd)
            except OSError:
                pass


class BoardRig(FlyingStack):
    """quad-sitl --board and quad-autopilot --profile hardware, a ground station on the
    autopilot and a truth client on the SITL's control link (``truth``, the FlyingStack's
    ``sim``: waiting and reading are the integration rig's)."""

    def __init__(self, start_process, tmp_path, *, flavour: str, board_url: str, autopilot_url: str,
                 heading_deg: float = 0.0, params: dict | None = None, camera: bool = False,
                 speed: float = SPEED):
        self.speed = speed
        self.ctl_port, self.gcs_port = free_udp_ports(2)
        pfile = tmp_path / "hw.parm"
        pfile.write_text("".join(f"{k} {v}\n" for k, v in (params or {}).items()))
        # --camera-out: the SITL's camera plays quad-camera, to the autopilot's serving link
        cam = ["--camera-out", f"udpout:127.0.0.1:{self.gcs_port}"] if camera else []
        self.sitl = start_process(SITL + ["--board", flavour, "--speed", str(speed), "--board-heading",
                                          str(heading_deg), "--autopilot", board_url, "--control",
                                          f"udpin:127.0.0.1:{self.ctl_port}"] + cam, name="quad-sitl-board")
        self.ap = start_process(AUTOPILOT + ["--profile", "hardware", "--sim", autopilot_url, "--gcs",
                                             f"udpin:127.0.0.1:{self.gcs_port}", "--params", str(pfile)],
                                name="quad-autopilot-hw")
        self.gcs = Station(f"udpout:127.0.0.1:{self.gcs_port}")
        self.truth = self.sim = Station(f"udpout:127.0.0.1:{self.ctl_port}")

    def position(self):
        return self.vehicle_truth()

    def yaw(self) -> float:
        return quat_to_euler(tuple(self.truth.msg(SIM, "HIL_STATE_QUATERNION").attitude_quaternion))[2]

    def board_said(self, fragment: str) -> bool:
        return self.truth.text_seen(fragment, SIM)

    def take_off(self) -> None:
        self.wait(self.prearm_ok, 30.0, "pre-arm checks (board found, estimator converged)")
        result, _ = self.gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert result == mavlink.MAV_RESULT_ACCEPTED
        result, _ = self.gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
        assert result == mavlink.MAV_RESULT_ACCEPTED
        self.wait(lambda: self.gcs.text_seen("board: engaged"), 10.0, "the board to engage")
        self.wait(lambda: (self.gcs.msg(AP, "HEARTBEAT") or 0) and self.gcs.msg(AP, "HEARTBEAT").custom_mode == HOLD,
                  20.0, "take-off complete (HOLD)")

    def hover(self, seconds: float):
        """Truth samples over ``seconds`` of simulated time: (height, north, east, yaw) lists."""
        t_end = self.sim_time() + seconds
        out = []
        last = None
        deadline = time.monotonic() + seconds / self.speed * 3 + 5.0
        while self.sim_time() < t_end and time.monotonic() < deadline:
            self.gcs.pump(0.01)
            self.truth.pump(0.0)
            p = self.position()
            if p is not None and p is not last:
                last = p
                out.append((-p.z, p.x, p.y, self.yaw()))
        assert self.sim_time() >= t_end, "the simulation stalled"
        return out

    def close(self) -> None:
        self.gcs.close()
        self.truth.close()


def _spread(values) -> float:
    return max(values) - min(values)


def test_px4_board_over_a_pty_hovers_then_fails_safe_when_setpoints_stop(start_process, tmp_path):
    cable = PtyCable()
    rig = BoardRig(start_process, tmp_path, flavour="px4", board_url=f"{cable.path_a},921600",
                   autopilot_url=f"serial:{cable.path_b}:921600", heading_deg=20.0)
    try:
        rig.wait(lambda: rig.truth.msg(SIM, "HIL_STATE_QUATERNION") is not None, 15.0, "truth")
        yaw0 = rig.yaw()                      # HOLD keeps the heading of the take-off
        rig.take_off()
        assert rig.board_said("board: mode OFFBOARD") and rig.board_said("board: armed")
        samples = rig.hover(3.0)
        heights = [s[0] for s in samples]
        assert len(samples) >= 80
        assert all(abs(h - 1.0) < 0.12 for h in heights), (min(heights), max(heights))
        drift = max(math.hypot(s[1] - samples[0][1], s[2] - samples[0][2]) for s in samples)
        assert drift < 0.25, f"horizontal drift {drift:.3f} m in a 3 s hover"
        # a heading-frame error of 20 degrees would turn the vehicle (or spin it): the yaw holds
        # in the board's frame our heading is 20 degrees off: sent unaligned (or aligned the wrong
        # way) the vehicle would settle 20 (40) degrees away from the take-off heading
        turned = [abs(math.atan2(math.sin(s[3] - yaw0), math.cos(s[3] - yaw0))) for s in samples]
        assert max(turned) < math.radians(5), f"heading {math.degrees(max(turned)):.1f} deg off the take-off's"
        assert rig.sitl.wait_for_output("companion heard (system 1 component 191)", 1.0)
        assert cable.bytes["a->b"] > 50_000 and cable.bytes["b->a"] > 10_000   # it all went over the pty

        # the companion dies: the board's offboard-loss failsafe takes over
        rig.ap.popen.kill()
        rig.ap.popen.wait(5.0)
        t_kill = rig.sim_time()
        rig.wait(lambda: rig.board_said("no offboard signal"), 10.0, "the board's offboard-loss failsafe")
        rig.wait(lambda: rig.board_said("AUTO.LAND"), 5.0, "the failsafe descent")
        fastest = 0.0
        deadline = time.monotonic() + 15.0
        while not rig.board_said("disarmed: landing detected") and time.monotonic() < deadline:
            rig.truth.pump(0.01)
            p = rig.position()
            if p is not None:
                fastest = max(fastest, p.vz)
        assert rig.board_said("disarmed: landing detected"), [t for _, _, t in rig.truth.texts[-6:]]
        assert -rig.position().z < 0.05
        assert 0.2 < fastest < 1.0, f"descent {fastest:.2f} m/s: controlled, not a fall"
        assert rig.sim_time() - t_kill < 12.0
    finally:
        rig.close()
        cable.close()


def test_ardupilot_board_in_guided_nogps_with_rate_setpoints_levels_off_when_they_stop(start_process, tmp_path):
    board_port = free_udp_ports(1)[0]
    rig = BoardRig(start_process, tmp_path, flavour="ardupilot", board_url=f"udpin:127.0.0.1:{board_port}",
                   autopilot_url=f"udpout:127.0.0.1:{board_port}", params={"OFFB_MODE": 1})
    try:
        rig.take_off()
        assert rig.board_said("board: mode GUIDED_NOGPS")
        heights = [s[0] for s in rig.hover(2.0)]
        assert all(abs(h - 1.0) < 0.12 for h in heights), (min(heights), max(heights))
        # body-rate targets would be held until GUID_TIMEOUT if the companion died (and tumble the
        # vehicle): switch to attitude targets in flight before the companion goes
        assert rig.gcs.param_set("OFFB_MODE", 0.0).param_value == 0.0
        heights = [s[0] for s in rig.hover(0.5)]
        assert all(abs(h - 1.0) < 0.12 for h in heights), (min(heights), max(heights))
        rig.ap.popen.kill()
        rig.ap.popen.wait(5.0)
        rig.wait(lambda: rig.board_said("GUID_TIMEOUT"), 10.0, "the guided timeout")
        after = rig.hover(2.0)
        heights = [s[0] for s in after]
        # level, climb rate zero: it neither falls nor climbs away (it may have drifted on the
        # last target for GUID_TIMEOUT before that, as ArduPilot does)
        # (how far it sank on the last target depends on how loaded the machine was: only "not
        # fallen" is asserted of the height itself, the level-off by the spread)
        assert min(heights) > 0.2 and _spread(heights) < 0.12, f"height {min(heights):.2f}..{max(heights):.2f} m"
        assert not rig.board_said("disarmed")
    finally:
        rig.close()


def test_hardware_profile_tracks_a_moving_target_seen_by_the_camera_node(start_process, tmp_path):
    """The whole hardware path: board (heading 30 degrees off), camera node LANDING_TARGET on a
    ground-station link, our estimator and loops in TRACK, SET_ATTITUDE_TARGET to the board."""
    board_port = free_udp_ports(1)[0]
    # real time: tracking is the most timing-sensitive flight, and a board does not lockstep
    rig = BoardRig(start_process, tmp_path, flavour="px4", board_url=f"udpin:127.0.0.1:{board_port}",
                   autopilot_url=f"udpout:127.0.0.1:{board_port}", heading_deg=-30.0, camera=True, speed=1.0)
    try:
        rig.take_off()
        # the camera node's LANDING_TARGET reached the estimator: it streams its target estimate
        rig.wait(lambda: rig.gcs.msg(AP, "LANDING_TARGET") is not None, 5.0, "a target estimate")
        upload_target_path(rig.truth, circle_through_origin(1.0), 0.5, drain=(rig.gcs,))
        assert rig.gcs.command(mavlink.MAV_CMD_DO_FOLLOW, 201.0, timeout=5.0)[0] == mavlink.MAV_RESULT_ACCEPTED
        rig.wait(lambda: rig.gcs.msg(AP, "HEARTBEAT").custom_mode == TRACK, 5.0, "TRACK")
        rig.hover(1.5)                                # settle behind the accelerating target
        errors = []
        t_end = rig.sim_time() + 4.0
        deadline = time.monotonic() + 4.0 * 3 + 5.0
        last = None
        while rig.sim_time() < t_end and time.monotonic() < deadline:
            rig.gcs.pump(0.01)
            rig.truth.pump(0.0)
            v, tg = rig.position(), rig.truth.msg(TARGET, "LOCAL_POSITION_NED")
            if v is not None and tg is not None and v is not last:
                last = v
                errors.append(math.hypot(v.x - tg.x, v.y - tg.y))
        assert len(errors) > 80
        rms = math.sqrt(sum(e * e for e in errors) / len(errors))
        assert rms < 0.2, f"tracking RMS {rms:.3f} m over 4 s; autopilot: {[t for _, _, t in rig.gcs.texts[-6:]]}"
        assert rig.gcs.msg(AP, "HEARTBEAT").custom_mode == TRACK
        assert rig.gcs.msg(AP, "LANDING_TARGET") is not None     # the estimate, from the camera node's input
    finally:
        rig.close()


def test_board_supervision_refusal_and_a_pilot_taking_over(start_process, tmp_path):
    """One autopilot, a scripted board: it refuses OFFBOARD (we disarm after OFFB_ENGAGE_TMO);
    then it accepts, and a pilot takes it over and gives it back; then it disarms by itself."""
    board_port, gcs = autopilot_on_a_scripted_board(start_process, tmp_path,
                                                      "OFFB_ENGAGE_TMO 1.0\nOFFB_IMU_RATE 200\nARM_AUTO_DISARM 0\n")
    board = ScriptedBoard(board_port, gcs, accept_mode=False)
    S = mavlink
    try:
        board.wait_for_companion()
        board.serve(1.0)
        got = board.got
        intervals = {int(m.param1): m.param2 for m in board.commands(S.MAV_CMD_SET_MESSAGE_INTERVAL)}
        assert intervals.get(S.MAVLINK_MSG_ID_HIGHRES_IMU) == pytest.approx(1e6 / 200)
        assert S.MAVLINK_MSG_ID_ATTITUDE_QUATERNION in intervals
        sps = [m for m in got if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert sps and all(m.thrust == 0.0 and m.target_system == 1 for m in sps)
        assert all(abs(quat_to_euler(tuple(m.q))[0]) < 1e-6 and abs(quat_to_euler(tuple(m.q))[1]) < 1e-6 for m in sps)
        assert all(m.get_srcComponent() == 191 for m in got)   # we are the companion computer

        # 1. the board refuses OFFBOARD: said, and we disarm after OFFB_ENGAGE_TMO
        assert gcs.command(S.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, FORCE)[0] == S.MAV_RESULT_ACCEPTED  # no sensors
        board.serve(2.0)
        modes = board.commands(S.MAV_CMD_DO_SET_MODE)
        assert modes and all(m.param2 == 6 for m in modes)   # PX4 OFFBOARD
        texts = [t for _, _, t in gcs.texts]
        assert gcs.text_seen("board: refused mode change"), texts
        assert gcs.text_seen("board: not engaged after 1 s"), texts
        hb = gcs.msg(AP, "HEARTBEAT")
        assert hb is not None and not hb.base_mode & S.MAV_MODE_FLAG_SAFETY_ARMED
        assert [m for m in board.commands(S.MAV_CMD_COMPONENT_ARM_DISARM) if m.param1 == 1.0] == []  # not outside OFFBOARD

        # 2. it accepts: engaged
        board.accept_mode = True
        assert gcs.command(S.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, FORCE)[0] == S.MAV_RESULT_ACCEPTED
        board.serve(1.0)
        assert board.mode == 6 << 16 and board.armed
        assert gcs.text_seen("board: engaged"), [t for _, _, t in gcs.texts]
        # 3. a pilot switches the board to POSCTL: announced, and not asked back; setpoints stay live
        board.mode = 3 << 16
        board.heartbeat()
        board.serve(1.0)
        assert gcs.text_seen("board: left OFFBOARD for POSCTL")
        asked = len(board.commands(S.MAV_CMD_DO_SET_MODE))
        setpoints = sum(m.get_type() == "SET_ATTITUDE_TARGET" for m in board.got)
        board.serve(1.0)
        assert len(board.commands(S.MAV_CMD_DO_SET_MODE)) == asked
        assert sum(m.get_type() == "SET_ATTITUDE_TARGET" for m in board.got) > setpoints + 30
        # ... and back: we follow it again
        board.mode = 6 << 16
        board.heartbeat()
        board.serve(0.4)
        assert gcs.text_seen("board: back in OFFBOARD")
        # 4. the board disarms by itself (its land detector, a kill switch): so do we
        disarms = len([m for m in board.commands(S.MAV_CMD_COMPONENT_ARM_DISARM) if m.param1 == 0.0])
        board.armed = False
        board.heartbeat()
        board.serve(1.0)
        assert gcs.text_seen("board: disarmed by itself")
        # HEARTBEAT is 1 Hz of the board's IMU clock, slower than the wall clock here (~1.25 s):
        # the one after the disarm may come after serve(1.0) ended, so serve on until it does
        end = time.monotonic() + 2.0
        while gcs.msg(AP, "HEARTBEAT").base_mode & S.MAV_MODE_FLAG_SAFETY_ARMED and time.monotonic() < end:
            board.serve(0.1)
        hb = gcs.msg(AP, "HEARTBEAT")
        assert hb is not None and not hb.base_mode & S.MAV_MODE_FLAG_SAFETY_ARMED
        assert len([m for m in board.commands(S.MAV_CMD_COMPONENT_ARM_DISARM) if m.param1 == 0.0]) == disarms
    finally:
        board.close()
        gcs.close()
