"""pymavlink, imported once the way mavhealth needs it: MAVLink 2 and the ardupilotmega dialect.

pymavlink reads ``MAVLINK20`` and ``MAVLINK_DIALECT`` from the environment when it is first imported,
so every module that needs pymavlink's connections or message definitions imports them from here.
"""

import os

os.environ.setdefault("MAVLINK20", "1")  # must precede the pymavlink import
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
from pymavlink import DFReader, mavutil  # noqa: E402

mavlink = mavutil.mavlink

__all__ = ["DFReader", "mavlink", "mavutil"]
