"""What the simulator tests share: a tlog read back through pymavlink, message by message."""

from pathlib import Path

from pymavlink import mavutil  # MAVLink 2: MAVLINK20=1, set by conftest.py before this import


def read_tlog(path: Path, strict: bool = False) -> list:
    """Every message of the tlog at ``path`` (pymavlink's ardupilotmega dialect); ``strict``: assert that
    none is BAD_DATA."""
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    msgs = []
    try:
        while (m := conn.recv_msg()) is not None:
            if strict:
                assert m.get_type() != "BAD_DATA", m
            msgs.append(m)
    finally:
        conn.close()
    return msgs
