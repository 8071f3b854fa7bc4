"""State estimation: the EKF (filterpy) and the Frenet-Serret frame (paper eqs. 9-12)."""
from .ekf import Ekf
from .frenet import FilteredDifferentiator, FrenetReference, frenet_frame, tilt_for_acceleration
from .types import AttitudeReference, EkfParams, FrenetFrame, NavEstimate, TestRatios

__all__ = ["Ekf", "EkfParams", "NavEstimate", "TestRatios", "FrenetFrame", "AttitudeReference",
           "frenet_frame", "FrenetReference", "FilteredDifferentiator", "tilt_for_acceleration"]
