"""quad-gcs: the operator's command line. Speaks MAVLink only; imports nothing of sitl or autopilot."""
