"""quad-sitl: the simulated world (vehicle, sensors, camera, target) behind a MAVLink link."""
