"""The hardware profile's link to a flight-control board (PX4 in OFFBOARD, ArduPilot Copter in
GUIDED_NOGPS): what replaces the SITL's HIL_ACTUATOR_CONTROLS when the board flies the motors.

:class:`OffboardLink` is a :class:`~autopilot.services.sim_link.SimLink` (the same sensor-loss
watch, the same place in the app's loop) that

* says who we are on the board's link: a companion computer (component 191,
  MAV_TYPE_ONBOARD_CONTROLLER) with its HEARTBEAT at 1 Hz;
* learns the board from its HEARTBEAT (system, component, PX4 or ArduPilot, mode, armed) and
  asks it once for the sensor rates we need (SET_MESSAGE_INTERVAL: HIGHRES_IMU at
  OFFB_IMU_RATE, ATTITUDE_QUATERNION, OPTICAL_FLOW_RAD and DISTANCE_SENSOR at 50 Hz);
* keeps the board's attitude (ATTITUDE_QUATERNION) to align heading frames
  (``autopilot.hardware``);
* streams SET_ATTITUDE_TARGET at OFFB_RATE (flight clock) from every IMU sample, armed or not:
  a board only enters its setpoint mode while setpoints arrive (PX4 wants them above 2 Hz
  before the switch; both boards leave or level off when they stop: COM_OF_LOSS_T,
  GUID_TIMEOUT).  Disarmed or armed on the ground: level at the board's heading, thrust 0;
  in flight: the cascade's attitude (or body-rate) setpoint and collective;
* engages and releases the board with our commander: when we arm, it requests the setpoint
  mode (DO_SET_MODE) and then arming (ARM_DISARM), repeated every 0.5 s until the board's
  HEARTBEAT shows both; when we disarm, it disarms the board.  A board that does not follow
  within OFFB_ENGAGE_TMO disarms us (with the board's refusal in a STATUSTEXT);
* supervises the board: its HEARTBEAT lost for OFFB_BOARD_TMO (wall clock), the board
  disarming by itself (we disarm too), or the board leaving the setpoint mode in flight
  (a pilot or a board failsafe took over: we say so and do not fight it by asking again).
  When our IMU stream is lost in flight we do not disarm the board: our setpoints stop and
  the board's own offboard-loss failsafe brings it down, which is what that failsafe is for.

The board's STATUSTEXTs are relayed to the ground stations, prefixed ``board:``.
"""
from __future__ import annotations

import math
import time

from autopilot.commander import Mode
from autopilot.hardware import (MAV_COMP_ID_ONBOARD_COMPUTER, PX4, AttitudeTarget, attitude_target,
                                board_attitude, board_flavour, board_mode_name, setpoint_custom_mode, setpoint_mode_request,
                                takes_setpoints, wrap_pi, yaw_of)
from autopilot.services.sim_link import SimLink
from mavio.link import Link, mavlink

__all__ = ["OffboardLink", "BoardState"]

_S = mavlink
_REQUEST_EVERY_S = 0.5       # engage / release / stream-rate requests are repeated this often (wall)
_RATE_REQUEST_TRIES = 4
_YAW_OFFSET_GAIN = 0.05      # per ATTITUDE_QUATERNION (50 Hz: about 0.4 s time constant)
_MANAGED = frozenset({"HEARTBEAT", "COMMAND_ACK", "ATTITUDE_QUATERNION", "STATUSTEXT"})
_CRITICAL, _WARNING, _NOTICE, _INFO = 2, 4, 5, 6   # MAV_SEVERITY


class BoardState:
    """What we know of the board (from its HEARTBEAT and acks)."""

    __slots__ = ("system", "component", "flavour", "custom_mode", "armed", "heard_wall", "lost", "mode_name")

    def __init__(self):
        self.system = 1
        self.component = 1
        self.flavour: str | None = None
        self.custom_mode = 0
        self.armed = False
        self.heard_wall: float | None = None
        self.lost = False
        self.mode_name = "?"

    @property
    def known(self) -> bool:
        return self.flavour is not None and not self.lost

    @property
    def takes_setpoints(self) -> bool:
        return self.flavour is not None and takes_setpoints(self.flavour, self.custom_mode)


class OffboardLink(SimLink):
    """The board link of ``quad-autopilot --profile hardware``; see the module doc."""

    def __init__(self, url: str, *, system: int = 1, loss_timeout: float = 0.5, link: Link | None = None,
                 clock=time.monotonic):
        super().__init__(url, system=system, component=MAV_COMP_ID_ONBOARD_COMPUTER, lockstep=False,
                         loss_timeout=loss_timeout, link=link)
        self.clock = clock
        self.vehicle = None            # the Autopilot (attach()): params, commander, estimate, cascade, announce
        self.board = BoardState()
        self.attitude = None           # latest BoardAttitude
        self.yaw_offset: float | None = None   # board yaw - our yaw (filtered)
        self.counters = {"setpoints": 0, "board_attitude": 0, "bad_attitude": 0, "requests": 0, "acks": 0,
                         "refused": 0, "relayed_texts": 0}
        self.last_target: AttitudeTarget | None = None
        self._next_sp_t = -math.inf
        self._engaged = False          # the board is armed in its setpoint mode for us
        self._want_armed = False
        self._engage_since: float | None = None
        self._handed_back = False      # the board left the setpoint mode in flight: do not ask again
        self._next_request = 0.0
        self._rates_pending: dict[int, int] = {}   # msgid -> tries left
        self._rates_asked_for: tuple | None = None
        self._last_refusal = ""
        self._asked_mode: int | None = None    # the custom_mode / armed state our last request asked for
        self._asked_arm: bool | None = None

    def attach(self, vehicle) -> None:
        self.vehicle = vehicle

    # ------------------------------------------------------------------ params
    def _p(self, name: str) -> float:
        return self.vehicle.params[name]

    def _announce(self, severity: int, text: str) -> None:
        if self.vehicle is not None:
            self.vehicle.announce(severity, text)

    # ------------------------------------------------------------------ receiving
    def recv(self) -> list:
        """The board's sensor messages for the app; board management handled here."""
        msgs = self.link.recv()
        if not msgs:
            return msgs
        out = []
        for m in msgs:
            kind = m.get_type()
            if kind not in _MANAGED:
                out.append(m)
            elif kind == "HEARTBEAT":
                self._on_heartbeat(m)
            elif kind == "ATTITUDE_QUATERNION":
                self._on_attitude(m)
            elif kind == "COMMAND_ACK":
                self._on_ack(m)
            elif kind == "STATUSTEXT":
                self._on_text(m)
        return out

    def _from_board(self, m) -> bool:
        b = self.board
        return b.flavour is not None and m.get_srcSystem() == b.system and m.get_srcComponent() == b.component

    def _on_heartbeat(self, m) -> None:
        flavour = board_flavour(m.type, m.autopilot)
        if flavour is None:
            return
        b = self.board
        now = self.clock()
        first = b.flavour is None or b.lost or (m.get_srcSystem(), m.get_srcComponent()) != (b.system, b.component)
        if first:
            b.system, b.component, b.flavour = m.get_srcSystem(), m.get_srcComponent(), flavour
            self._announce(_INFO if not b.lost else _NOTICE,
                           f"board: {'found' if not b.lost else 'back'}: {flavour.upper()} system {b.system} "
                           f"component {b.component}, {board_mode_name(flavour, m.custom_mode)}, "
                           f"{'armed' if m.base_mode & _S.MAV_MODE_FLAG_SAFETY_ARMED else 'disarmed'}")
            b.lost = False
            self._request_stream_rates()
        armed = bool(m.base_mode & _S.MAV_MODE_FLAG_SAFETY_ARMED)
        was_armed, was_setpoint_mode = b.armed, b.takes_setpoints
        b.heard_wall = now
        self._board_state(m.custom_mode, armed)
        if not first:
            self._board_changed(was_armed, was_setpoint_mode)

    def _board_state(self, custom_mode: int, armed: bool) -> None:
        b = self.board
        b.custom_mode, b.armed = custom_mode, armed
        b.mode_name = board_mode_name(b.flavour, custom_mode)

    def _board_changed(self, was_armed: bool, was_setpoint_mode: bool) -> None:
        """Engaged at last; or the board's own decisions: disarmed, or left the setpoint mode."""
        b = self.board
        v = self.vehicle
        if b.armed and b.takes_setpoints and self._want_armed and not self._engaged:
            self._engaged = True
            self._engage_since = None
            if self._handed_back:
                # someone (a pilot) switched the board back: it flies our live setpoints again
                self._handed_back = False
                self._announce(_NOTICE, f"board: back in {b.mode_name}: it follows our setpoints again")
            else:
                self._announce(_INFO, f"board: engaged ({b.mode_name}, armed): it follows our setpoints")
            return
        if was_armed and not b.armed:
            if self._want_armed and (self._engaged or self._handed_back):
                # its land detector, a kill switch, a pilot: we follow, not the other way round
                self._announce(_CRITICAL, f"board: disarmed by itself ({b.mode_name}); disarming")
                if v is not None and v.commander.armed:
                    v.commander.disarm(force=True)
            self._engaged = False
            self._handed_back = False
            return
        if not self._engaged:
            return
        if was_setpoint_mode and not b.takes_setpoints:
            self._engaged = False
            self._handed_back = True
            self._announce(_CRITICAL, f"board: left {'OFFBOARD' if b.flavour == PX4 else 'GUIDED_NOGPS'} for "
                                      f"{b.mode_name}; our setpoints are ignored, control stays with the board")

    def _on_attitude(self, m) -> None:
        if self.board.flavour is not None and not self._from_board(m):
            return
        att = board_attitude(m.time_boot_ms, m.q1, m.q2, m.q3, m.q4, m.rollspeed, m.pitchspeed, m.yawspeed)
        if att is None:
            self.counters["bad_attitude"] += 1
            return
        self.counters["board_attitude"] += 1
        self.attitude = att
        est = self.vehicle.estimate if self.vehicle is not None else None
        if est is not None and getattr(est, "aligned", True):
            d = wrap_pi(yaw_of(att.q) - est.yaw)
            if self.yaw_offset is None:
                self.yaw_offset = d
            else:
                self.yaw_offset = wrap_pi(self.yaw_offset + _YAW_OFFSET_GAIN * wrap_pi(d - self.yaw_offset))

    def _on_ack(self, m) -> None:
        if not self._from_board(m):
            return
        self.counters["acks"] += 1
        if m.command == _S.MAV_CMD_SET_MESSAGE_INTERVAL:
            # which stream it was is not in the ack: the oldest one asked for (asked in order)
            if self._rates_pending:
                msgid = next(iter(self._rates_pending))
                self._rates_pending.pop(msgid)
                if m.result != _S.MAV_RESULT_ACCEPTED:
                    self._announce(_WARNING, f"board: refused the rate of message {msgid} (result {m.result}); "
                                             f"using what it streams")
            return
        b = self.board
        if m.result == _S.MAV_RESULT_ACCEPTED and m.command in (_S.MAV_CMD_DO_SET_MODE,
                                                               _S.MAV_CMD_COMPONENT_ARM_DISARM):
            # act on the ack (its HEARTBEAT confirms within a second): engaging takes two round
            # trips, not two heartbeats
            was_armed, was_setpoint_mode = b.armed, b.takes_setpoints
            if m.command == _S.MAV_CMD_DO_SET_MODE and self._asked_mode is not None:
                self._board_state(self._asked_mode, b.armed)
            elif m.command == _S.MAV_CMD_COMPONENT_ARM_DISARM and self._asked_arm is not None:
                self._board_state(b.custom_mode, self._asked_arm)
            self._next_request = 0.0
            self._board_changed(was_armed, was_setpoint_mode)
            return
        if m.result not in (_S.MAV_RESULT_ACCEPTED, _S.MAV_RESULT_IN_PROGRESS):
            self.counters["refused"] += 1
            what = {_S.MAV_CMD_DO_SET_MODE: "mode change", _S.MAV_CMD_COMPONENT_ARM_DISARM: "arm/disarm"}.get(
                m.command, f"command {m.command}")
            text = f"board: refused {what} (result {m.result})"
            if text != self._last_refusal:
                self._last_refusal = text
                self._announce(_WARNING, text)

    def _on_text(self, m) -> None:
        if self.board.flavour is not None and not self._from_board(m):
            return
        text = m.text if isinstance(m.text, str) else bytes(m.text).decode("utf-8", "replace")
        text = text.rstrip("\x00")
        if text:
            self.counters["relayed_texts"] += 1
            self._announce(min(max(int(m.severity), 0), 7), f"board: {text}")

    # ------------------------------------------------------------------ periodic (wall clock)
    def heartbeat_due(self, wall: float, custom_mode: int, armed: bool) -> float:
        """Our companion HEARTBEAT at 1 Hz, then supervision and requests to the board."""
        if wall >= self._next_heartbeat:
            self.link.mav.heartbeat_send(_S.MAV_TYPE_ONBOARD_CONTROLLER, _S.MAV_AUTOPILOT_INVALID, 0, 0,
                                         _S.MAV_STATE_ACTIVE)
            self._next_heartbeat = wall + 1.0
        if self.vehicle is not None:
            self._supervise(wall)
        return self._next_heartbeat

    def _supervise(self, wall: float) -> None:
        b = self.board
        v = self.vehicle
        if b.flavour is not None and not b.lost and b.heard_wall is not None \
                and wall - b.heard_wall > self._p("OFFB_BOARD_TMO"):
            # announced only: whether the board still flies our setpoints we cannot know, and
            # taking the setpoints away (the cascade held at rest) in flight would drop it
            b.lost = True
            self._announce(_CRITICAL, f"board: no HEARTBEAT for {self._p('OFFB_BOARD_TMO'):g} s")
        want = bool(v.commander.armed)
        if want != self._want_armed:
            self._want_armed = want
            self._engage_since = wall if want and not self._engaged else None
            self._next_request = wall
            if not want:
                self._handed_back = False
                if v.commander.terminated and b.armed:
                    self._announce(_CRITICAL, "board: our sensor stream is lost; setpoints stop and the board's "
                                              "offboard-loss failsafe takes over")
        if want and self._engage_since is not None and wall - self._engage_since > self._p("OFFB_ENGAGE_TMO"):
            self._engage_timeout()
            return
        if wall < self._next_request or not b.known:
            return
        self._next_request = wall + _REQUEST_EVERY_S
        if self._rates_pending:
            self._request_stream_rates(retry=True)
        if want:
            if self._engaged or self._handed_back:
                return
            if not b.takes_setpoints:
                params = setpoint_mode_request(b.flavour)
                self._asked_mode = setpoint_custom_mode(b.flavour)
                self._command(_S.MAV_CMD_DO_SET_MODE, *params)
            elif not b.armed:
                self._asked_arm = True
                self._command(_S.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        elif b.armed and not v.commander.terminated and (self._engaged or b.takes_setpoints):
            # we own the board's arming while it flies our setpoints: disarm it with us
            self._asked_arm = False
            self._command(_S.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
        elif not b.armed:
            self._engaged = False

    def _engage_timeout(self) -> None:
        b = self.board
        self._engage_since = None
        state = f"{b.mode_name}, {'armed' if b.armed else 'disarmed'}" if b.known else "no board HEARTBEAT"
        reason = f" ({self._last_refusal[7:]})" if self._last_refusal else ""
        self._announce(_CRITICAL, f"board: not engaged after {self._p('OFFB_ENGAGE_TMO'):g} s ({state}){reason}; "
                                  f"disarming")
        self.vehicle.commander.disarm(force=True)

    def _command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        b = self.board
        self.counters["requests"] += 1
        self.link.mav.command_long_send(b.system, b.component, command, 0, *p)

    def _request_stream_rates(self, retry: bool = False) -> None:
        """SET_MESSAGE_INTERVAL for the sensor streams our estimator needs (until acked)."""
        if self.vehicle is None:
            return
        wanted = {_S.MAVLINK_MSG_ID_HIGHRES_IMU: self._p("OFFB_IMU_RATE"),
                  _S.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
                  _S.MAVLINK_MSG_ID_OPTICAL_FLOW_RAD: 50.0,
                  _S.MAVLINK_MSG_ID_DISTANCE_SENSOR: 50.0}
        if not retry:
            self._rates_pending = {msgid: _RATE_REQUEST_TRIES for msgid in wanted}
        for msgid in list(self._rates_pending):
            tries = self._rates_pending[msgid]
            if tries <= 0:
                self._rates_pending.pop(msgid)
                self._announce(_WARNING, f"board: no ack for the rate of message {msgid}; using what it streams")
                continue
            self._rates_pending[msgid] = tries - 1
            self._command(_S.MAV_CMD_SET_MESSAGE_INTERVAL, float(msgid), 1e6 / wanted[msgid])

    # ------------------------------------------------------------------ per IMU sample
    def send_actuators(self, time_usec: int, motors, armed: bool) -> None:
        """Instead of motor commands: a SET_ATTITUDE_TARGET when one is due (OFFB_RATE)."""
        v = self.vehicle
        if v is None:
            return
        t = v.gate.flight_s
        if t < self._next_sp_t and t > self._next_sp_t - 1.0:
            return
        period = 1.0 / max(1.0, self._p("OFFB_RATE"))
        self._next_sp_t = self._next_sp_t + period if t - self._next_sp_t < period else t + period
        if armed and not self._engaged and not self._handed_back:
            # the board is not flying our setpoints yet: nothing may wind up in the cascade
            # meanwhile (its integrators, the altitude setpoint's slew), so it starts from rest
            # when the board engages, as it does from STANDBY.  Once handed back (a pilot took
            # over) the setpoints stay live, so that switching the board back is not a drop.
            v.cascade.reset()
        status = v.cascade.status if armed else None
        est = v.estimate
        offset = self.yaw_offset or 0.0
        use_rates = self._p("OFFB_MODE") >= 0.5
        if status is None or est is None or (armed and v.commander.mode == Mode.STANDBY):
            # disarmed, idle on the ground (STANDBY) or no estimate yet: level, no thrust
            yaw = yaw_of(self.attitude.q) if self.attitude is not None else (est.yaw + offset if est else 0.0)
            target = attitude_target((math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)), (0.0, 0.0, 0.0),
                                     0.0, 0.0, use_rates=False)
        else:
            target = attitude_target(status.q_sp, status.rates_sp, status.thrust_sp, offset, use_rates=use_rates)
        self.last_target = target
        self.counters["setpoints"] += 1
        b = self.board
        self.link.mav.set_attitude_target_send(int(t * 1000.0) & 0xFFFFFFFF, b.system, b.component,
                                               target.type_mask, target.q, target.rates[0], target.rates[1],
                                               target.rates[2], target.thrust)

    # ------------------------------------------------------------------ pre-arm
    def prearm_failures(self) -> tuple[str, ...]:
        b = self.board
        out = []
        if b.flavour is None:
            out.append("no flight-control board HEARTBEAT")
        elif b.lost:
            out.append("board HEARTBEAT lost")
        elif b.armed and not self._engaged:
            out.append(f"board armed by someone else ({b.mode_name})")
        if self.attitude is None:
            out.append("no ATTITUDE_QUATERNION from the board")
        return tuple(out)
