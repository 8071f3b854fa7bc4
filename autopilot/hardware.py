"""The hardware profile's mapping between a flight-control board's MAVLink and our units.

A real board (PX4 in OFFBOARD, ArduPilot Copter in GUIDED_NOGPS) does not take motor commands
from a companion computer: it takes an attitude (or body-rate) setpoint and a collective
thrust in SET_ATTITUDE_TARGET, and closes the attitude and rate loops itself on its own
attitude estimate.  This module is the pure part of that split (no I/O; the link and its
state machine are ``autopilot.services.offboard``):

* which board sent a HEARTBEAT (PX4 or ArduPilot, from ``autopilot``), the name of its mode,
  whether that mode is the one that takes our setpoints, and the command that requests it;
* ATTITUDE_QUATERNION, validated, as a :class:`BoardAttitude`;
* :func:`attitude_target`: our cascade's attitude setpoint, re-expressed in the board's
  heading frame, with the type mask of the chosen setpoint kind.

Heading frames: the board's yaw comes from its own magnetometer fusion and declination, ours
from our EKF, and the two may differ by a constant (or slowly drifting) angle.  Roll and pitch
both refer to gravity.  So the attitude we send is our setpoint rotated about the vertical by
(board yaw - our yaw), measured from the board's ATTITUDE_QUATERNION; the board then turns
to the heading we mean, not to the same number in its own frame.  Body rates and the
collective need no such rotation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["BoardAttitude", "AttitudeTarget", "board_attitude", "board_flavour", "board_mode_name",
           "takes_setpoints", "setpoint_custom_mode", "setpoint_mode_request", "attitude_target", "yaw_of", "rotate_yaw", "wrap_pi",
           "PX4", "ARDUPILOT", "PX4_OFFBOARD", "ARDUPILOT_GUIDED_NOGPS", "TYPEMASK_BODY_RATES_IGNORE",
           "TYPEMASK_THROTTLE_IGNORE", "TYPEMASK_ATTITUDE_IGNORE", "MAV_COMP_ID_ONBOARD_COMPUTER",
           "MAV_COMP_ID_CAMERA"]

PX4 = "px4"
ARDUPILOT = "ardupilot"
_MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_MAV_AUTOPILOT_PX4 = 12
_MAV_TYPE_GCS = 6
_MAV_TYPE_ONBOARD_CONTROLLER = 18
_MAV_TYPE_CAMERA = 30

MAV_COMP_ID_ONBOARD_COMPUTER = 191   # what we are on the board's link (a companion computer)
MAV_COMP_ID_CAMERA = 100             # quad-camera (the camera node)

# PX4: custom_mode = main << 16 | sub << 24; OFFBOARD is main mode 6.
PX4_MAIN_OFFBOARD = 6
PX4_OFFBOARD = PX4_MAIN_OFFBOARD << 16
_PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
             8: "RATTITUDE"}
_PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                 9: "PRECLAND"}
# ArduPilot Copter: custom_mode is the mode number.
ARDUPILOT_GUIDED_NOGPS = 20
_COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS"}

# SET_ATTITUDE_TARGET.type_mask bits (ATTITUDE_TARGET_TYPEMASK)
TYPEMASK_BODY_RATES_IGNORE = 0x07       # body roll, pitch and yaw rate
TYPEMASK_THROTTLE_IGNORE = 0x40
TYPEMASK_ATTITUDE_IGNORE = 0x80

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def wrap_pi(a: float) -> float:
    """An angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def yaw_of(q: Quat) -> float:
    """The Z-Y-X yaw of a body-to-NED quaternion."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotate_yaw(q: Quat, dyaw: float) -> Quat:
    """Rz(dyaw) * q: the same attitude seen from a heading frame turned by ``dyaw``."""
    c, s = math.cos(0.5 * dyaw), math.sin(0.5 * dyaw)
    w, x, y, z = q
    return (c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w)


# ---------------------------------------------------------------------- the board's identity and modes
def board_flavour(msg_type: int, autopilot: int) -> str | None:
    """PX4 or ArduPilot for a HEARTBEAT that comes from a flight controller; None otherwise
    (ground stations, companion computers, cameras, anything without a flight stack)."""
    if msg_type in (_MAV_TYPE_GCS, _MAV_TYPE_ONBOARD_CONTROLLER, _MAV_TYPE_CAMERA):
        return None
    if autopilot == _MAV_AUTOPILOT_PX4:
        return PX4
    if autopilot == _MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    return None


def board_mode_name(flavour: str, custom_mode: int) -> str:
    if flavour == PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = _PX4_MAIN.get(main, f"main {main}")
        if main == 4:
            name += "." + _PX4_AUTO_SUB.get(sub, f"sub {sub}")
        return name
    return _COPTER_MODES.get(custom_mode, f"mode {custom_mode}")


def takes_setpoints(flavour: str, custom_mode: int) -> bool:
    """True when the board's mode follows SET_ATTITUDE_TARGET (PX4 OFFBOARD, Copter GUIDED_NOGPS)."""
    if flavour == PX4:
        return (custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD
    if flavour == ARDUPILOT:
        return custom_mode == ARDUPILOT_GUIDED_NOGPS
    return False


def setpoint_custom_mode(flavour: str) -> int:
    """The HEARTBEAT custom_mode of the board's setpoint mode."""
    return PX4_OFFBOARD if flavour == PX4 else ARDUPILOT_GUIDED_NOGPS


def setpoint_mode_request(flavour: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 that ask the board for its setpoint mode."""
    if flavour == PX4:
        return 1.0, float(PX4_MAIN_OFFBOARD), 0.0      # custom mode enabled, main OFFBOARD
    return 1.0, float(ARDUPILOT_GUIDED_NOGPS), 0.0    # custom mode enabled, Copter mode 20


# ---------------------------------------------------------------------- inputs
@dataclass(frozen=True, slots=True)
class BoardAttitude:
    t_usec: int     # the board's clock
    q: Quat         # body -> NED in the board's heading frame, normalised
    rates: Vec3     # body rates [rad/s]


def board_attitude(time_boot_ms: int, q1: float, q2: float, q3: float, q4: float,
                   rollspeed: float, pitchspeed: float, yawspeed: float) -> BoardAttitude | None:
    """ATTITUDE_QUATERNION (q1..q4 = w, x, y, z) validated: finite, of about unit norm."""
    vals = (q1, q2, q3, q4, rollspeed, pitchspeed, yawspeed)
    if not all(math.isfinite(v) for v in vals):
        return None
    n = math.sqrt(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4)
    if not 0.9 < n < 1.1:
        return None
    return BoardAttitude(int(time_boot_ms) * 1000, (q1 / n, q2 / n, q3 / n, q4 / n),
                         (rollspeed, pitchspeed, yawspeed))


# ---------------------------------------------------------------------- output
@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """SET_ATTITUDE_TARGET's content: ``q`` in the board's heading frame."""
    q: Quat
    rates: Vec3
    thrust: float       # collective 0..1
    type_mask: int


def attitude_target(q_sp: Quat, rates_sp: Vec3, thrust: float, yaw_offset: float, *,
                    use_rates: bool = False) -> AttitudeTarget:
    """Our setpoint as the board must read it.

    ``yaw_offset`` = board yaw - our yaw.  ``use_rates`` False: the board tracks the attitude
    (body rates ignored: PX4 ignores them anyway, ArduPilot would add them as feed-forward,
    which a P-loop output is not); True: the board tracks the body rates (attitude ignored) and
    our own attitude loop, on our estimate, is in charge of the attitude.
    """
    thrust = 0.0 if not math.isfinite(thrust) else min(1.0, max(0.0, thrust))
    q = rotate_yaw(q_sp, yaw_offset) if yaw_offset else q_sp
    if use_rates:
        mask = TYPEMASK_ATTITUDE_IGNORE
    else:
        mask = TYPEMASK_BODY_RATES_IGNORE
    return AttitudeTarget(q, tuple(float(r) for r in rates_sp), thrust, mask)
