"""The autopilot's control loops (paper eqs. 13-18) and the cascade that composes them.

Onboard software: imports nothing of ``sitl`` or ``groundstation``; ``pid``, ``rate``,
``attitude`` and ``mixer`` import nothing outside this package either, so the SITL can
reuse them when it plays a flight-control board.  See docs/control.md.
"""
from .altitude import AltitudeControl, vision_depth, vision_height
from .attitude import AttitudeControl, quat_from_euler, quat_to_euler
from .cascade import Cascade
from .mixer import Mixer, MixerStatus, frame_rotors
from .pid import Pid
from .position import HorizontalControl
from .rate import RateControl
from .thrust import AttitudeSetpoint, acceleration_from_attitude, attitude_from_acceleration
from .types import ControlInput, ControlParams, ControlSetpoint, ControlStatus

__all__ = [
    "AltitudeControl", "AttitudeControl", "AttitudeSetpoint", "Cascade", "ControlInput", "ControlParams",
    "ControlSetpoint", "ControlStatus", "HorizontalControl", "Mixer", "MixerStatus", "Pid", "RateControl",
    "acceleration_from_attitude", "attitude_from_acceleration", "frame_rotors", "quat_from_euler",
    "quat_to_euler", "vision_depth", "vision_height",
]
