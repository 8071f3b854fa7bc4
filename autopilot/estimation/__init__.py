"""State estimation: the EKF (filterpy) and the Frenet-Serret frame (paper eqs. 9-12)."""
from .ekf import Ekf
from .types import AttitudeReference, EkfParams, FrenetFrame, NavEstimate, TestRatios

__all__ = ["Ekf", "EkfParams", "NavEstimate", "TestRatios", "FrenetFrame", "AttitudeReference"]
