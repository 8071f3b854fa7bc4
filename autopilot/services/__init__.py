"""The autopilot's MAVLink services (PX4-style modules, each small and testable alone).

* ``sim_link``: the sensor link to the simulator (or a board): heartbeat, actuator echo,
  sensor-loss detection.
* ``telemetry``: stream scheduling on the flight clock with a wall-clock fallback, and the
  builders of every telemetry message.
* ``commands``: COMMAND_LONG / COMMAND_INT normalisation, dispatch, COMMAND_ACK.
* ``param_service``: the parameter protocol on top of ``autopilot.params.ParamTable``.
* ``ftp``: MAVFTP answered with a NAK (so MAVProxy falls back to the parameter protocol).
"""
