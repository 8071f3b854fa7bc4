"""quad-autopilot: onboard software (EKF, Frenet-Serret references, PID cascade, modes, services).

Imports nothing of ``sitl`` or ``groundstation``: it knows only what reaches it over MAVLink.
"""
