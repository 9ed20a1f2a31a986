"""What the simulator tests share: a simulated flight's tlog, and a tlog read back through pymavlink,
message by message."""

from pathlib import Path

from pymavlink import mavutil  # MAVLink 2: MAVLINK20=1, set by conftest.py before this import

from sitl_stub.__main__ import main as sim_main


def sim_tlog(tmp_path_factory, name: str, *args: str) -> Path:
    """A flight of the simulator (``args``: its options), as fast as it runs, in a new temporary folder:
    the tlog ``<name>.tlog``."""
    path = tmp_path_factory.mktemp("tlogs") / f"{name}.tlog"
    assert sim_main(["--fast", "--tlog", str(path), "-q", *args]) == 0
    return path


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
