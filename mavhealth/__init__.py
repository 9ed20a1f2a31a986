"""mavhealth: per-motor health (loss of effectiveness) of multirotors from MAVLink and flight logs."""

__version__ = "0.1.0"
