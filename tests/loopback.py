"""Helpers of the tests that send MAVLink over loopback: free ports and a GCS stand-in."""

import socket
import threading

from pymavlink import mavutil  # MAVLink 2: MAVLINK20=1, set by conftest.py before this import


def free_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class GcsReceiver:
    """A ground station listening on ``udpin:127.0.0.1:<port>`` in a thread while the ``with`` block runs,
    keeping every message of ``types`` in ``messages`` (in arrival order)."""

    def __init__(self, types):
        self.port = free_port()
        self.types = list(types)
        self.messages: list = []
        self._conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", source_system=255)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)

    def _receive(self) -> None:
        while not self._stop.is_set():
            m = self._conn.recv_match(type=self.types, blocking=True, timeout=0.1)
            if m is not None:
                self.messages.append(m)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._conn.close()
