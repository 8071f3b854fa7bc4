"""Sensor models of the SITL: IMU, magnetometer, downward rangefinder, optical flow.

Each takes a `numpy.random.Generator` for reproducible noise and carries failure injection
(`sensor.failure = Failure.NONE | STOP | FREEZE | BIAS`, `sensor.fault_bias`).
"""
from .failure import Failure, parse_failure
from .flow import FlowConfig, FlowSample, OpticalFlow
from .imu import Imu, ImuConfig, ImuSample
from .mag import DEFAULT_FIELD_NED, MagConfig, Magnetometer
from .rangefinder import Rangefinder, RangefinderConfig

__all__ = ["Failure", "parse_failure", "Imu", "ImuConfig", "ImuSample", "Magnetometer", "MagConfig",
           "DEFAULT_FIELD_NED", "Rangefinder", "RangefinderConfig", "OpticalFlow", "FlowConfig", "FlowSample"]
