"""MAVLink numbers mavhealth uses, in one place: its own component id, the autopilot and vehicle types,
how many motors each modelled frame has, how many servo outputs a vehicle can have.

Values from the MAVLink common message set (``MAV_COMPONENT``, ``MAV_AUTOPILOT``, ``MAV_TYPE``) and
ArduPilot (``SERVO1..32_FUNCTION``).
"""

# mavhealth's own component id on the vehicle's system: MAV_COMP_ID_ONBOARD_COMPUTER
OWN_COMPID = 191

MAV_AUTOPILOT_INVALID = 8  # a component that is not a flight controller

MAV_TYPE_QUADROTOR = 2
MAV_TYPE_HEXAROTOR = 13
MAV_TYPE_OCTOROTOR = 14
# the vehicle types mavhealth models: MAV_TYPE → (name, motors)
MODELLED_TYPES = {MAV_TYPE_QUADROTOR: ("QUADROTOR", 4), MAV_TYPE_HEXAROTOR: ("HEXAROTOR", 6),
                  MAV_TYPE_OCTOROTOR: ("OCTOROTOR", 8)}
MOTORS_OF_TYPE = {name: n for name, n in MODELLED_TYPES.values()}  # by name
TYPE_NAMES = {0: "GENERIC", 1: "FIXED_WING", 3: "COAXIAL", 4: "HELICOPTER", 5: "ANTENNA_TRACKER",
              6: "GCS", 7: "AIRSHIP", 10: "GROUND_ROVER", 11: "SURFACE_BOAT", 12: "SUBMARINE",
              15: "TRICOPTER", 19: "VTOL_TAILSITTER_DUOROTOR", 20: "VTOL_TAILSITTER_QUADROTOR",
              21: "VTOL_TILTROTOR", 22: "VTOL_FIXEDROTOR", 29: "DODECAROTOR", 35: "DECAROTOR"}
# heartbeats of these types are never the vehicle, whatever autopilot they claim (a companion computer
# often says MAV_AUTOPILOT_GENERIC): GCS, onboard controller, gimbal, ADS-B, camera, charging station,
# FLARM, servo, Open Drone ID, battery, parachute, log, OSD, IMU, GPS, winch
NON_VEHICLE_TYPES = frozenset({6, 18, 26, 27, 30, 31, 32, 33, 34, 36, 37, 38, 39, 40, 41, 42})


def type_name(mav_type: int) -> str:
    if mav_type in MODELLED_TYPES:
        return MODELLED_TYPES[mav_type][0]
    return TYPE_NAMES.get(mav_type, f"MAV_TYPE {mav_type}")


# how the log files mavhealth reads start (the readers in mavhealth.ingest recognise them by it, and the
# sinks name an MCAP's input topics by it): PX4 ULog's magic, and DataFlash's first message header
# (A3 95, then type 0x80: the FMT message that opens an ArduPilot .bin); anything else is MAVLink
ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95\x80"

SIM_PARAM = "SIM_STUB"  # the bundled simulator announces itself with this parameter

N_SERVO_OUTPUTS = 32  # ArduPilot's SERVO1..32
PORT_OUTPUTS = 16  # outputs per SERVO_OUTPUT_RAW port (0: 1-16, 1: 17-32)
MAX_MOTORS = 32  # the most motors a record or a summary holds
