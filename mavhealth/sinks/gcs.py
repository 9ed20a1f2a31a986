"""Health back to the ground station: NAMED_VALUE_FLOAT ``LOE1``…``LOEn`` at a fixed rate of vehicle
time (:data:`DEFAULT_RATE_HZ`, 4 Hz: ArduPilot writes each NAMED_VALUE_FLOAT it receives into its
DataFlash log as an NVF record, so the rate is what the vehicle's own log keeps) and a STATUSTEXT on
every alert, sent over the input link (to the autopilot) and/or to each ``--gcs`` connection.

A motor not judged at a step (:attr:`Estimate.not_judged`, a LOE that is not finite, or on the ground
before it was ever judged in flight: :class:`~mavhealth.sinks.summary.JudgedTracker`) is sent as
NaN (a MAVLink float carries it), so that a ground station cannot read it as healthy (0.0).

Like every MAVLink component (the microservice rules), it sends a HEARTBEAT at 1 Hz of vehicle time
(``MAV_TYPE_ONBOARD_CONTROLLER``, ``MAV_AUTOPILOT_INVALID``, ``MAV_STATE_ACTIVE``) from the vehicle's
system id and its own component, so that a ground station that hears only this link has a component
to hang the values on; it comes with the estimates, so it stops when the monitor stops.

Names are checked when the sink is built: MAVLink allows 10 characters and MAVProxy graphs only
``[A-Z0-9_]+``. STATUSTEXT is at most 50 characters (checked in :mod:`mavhealth.health`).
"""

from __future__ import annotations

import logging
import math
import re

from ..dialect import mavlink
from ..errors import ConfigError
from ..events import Alert, Estimate, InputMessage
from ..ids import OWN_COMPID
from .summary import JudgedTracker

log = logging.getLogger(__name__)
NAME_RE = re.compile(r"^[A-Z0-9_]{1,10}$")
DEFAULT_RATE_HZ = 4.0
SEVERITY = {"ok": mavlink.MAV_SEVERITY_INFO, "warning": mavlink.MAV_SEVERITY_WARNING,
            "critical": mavlink.MAV_SEVERITY_CRITICAL}


class GcsSink:
    """Send through pymavlink connections (``conn.mav``). ``source_system`` defaults to the vehicle's
    (set when it is identified), ``source_component`` to 191 (MAV_COMP_ID_ONBOARD_COMPUTER).
    ``heartbeat``: send the component's HEARTBEAT with the estimates, once a second of vehicle time
    (False where the caller sends its own, as the MAVProxy module does from its ``idle_task``)."""

    def __init__(self, links, n_motors: int, rate_hz: float = DEFAULT_RATE_HZ,
                 source_component: int = OWN_COMPID, source_system: int | None = None, prefix: str = "LOE",
                 heartbeat: bool = True):
        self.links = list(links)
        self.heartbeat = heartbeat
        self.names = [f"{prefix}{i + 1}" for i in range(n_motors)]
        for name in self.names:
            if not NAME_RE.match(name):
                raise ConfigError("NAMED_VALUE_FLOAT name", "1-10 of [A-Z0-9_]", name)
        if not rate_hz > 0:
            raise ConfigError("rate_hz", "> 0", rate_hz)
        self.period_s = 1.0 / rate_hz
        self.source_component = source_component
        self.source_system = source_system
        self._next_s = None
        self._next_heartbeat_s: float | None = None
        self._judged = JudgedTracker(n_motors)
        self.send_errors = 0
        for conn in self.links:
            conn.mav.srcComponent = source_component
            if source_system is not None:
                conn.mav.srcSystem = source_system

    def set_source_system(self, sysid: int) -> None:
        if self.source_system is None:
            self.source_system = sysid
            for conn in self.links:
                conn.mav.srcSystem = sysid

    def _send(self, fn_name: str, *args) -> None:
        for conn in self.links:
            try:
                getattr(conn.mav, fn_name)(*args)
            except OSError as exc:  # a GCS that went away must not stop the monitor
                self.send_errors += 1
                if self.send_errors <= 3:
                    log.warning("sending %s failed: %s", fn_name, exc)

    HEARTBEAT_PERIOD_S = 1.0

    def _heartbeat(self, t_s: float) -> None:
        """A HEARTBEAT once a second of vehicle time (at once when the time went back: a reboot)."""
        nxt = self._next_heartbeat_s
        if nxt is not None and nxt - self.HEARTBEAT_PERIOD_S <= t_s < nxt:
            return
        self._next_heartbeat_s = t_s + self.HEARTBEAT_PERIOD_S
        self._send("heartbeat_send", mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                   mavlink.MAV_STATE_ACTIVE)

    def estimate(self, e: Estimate) -> None:
        if self.heartbeat:
            self._heartbeat(e.t_s)
        reasons = self._judged.reasons(e)  # every estimate: the tracker learns what was judged in flight
        if self._next_s is not None and e.t_s < self._next_s - 1e-6:
            if e.t_s >= self._next_s - 10 * self.period_s:  # not a reboot: wait for the next slot
                return
        self._next_s = e.t_s + self.period_s
        # rounded, not truncated: t_s is the ATTITUDE's time_boot_ms / 1000, and int() of it times 1000
        # gave the millisecond before for 18 of 2,951 steps (bench/live_latency.py)
        t_ms = round(max(e.t_s, 0.0) * 1000) & 0xFFFFFFFF
        for name, value, reason in zip(self.names, e.loe, reasons, strict=True):
            # a motor not judged is sent as NaN (a MAVLink float carries it), never as a number
            value = math.nan if reason else float(value)
            self._send("named_value_float_send", t_ms, name.encode("ascii"), value)

    def alert(self, a: Alert) -> None:
        self._send("statustext_send", SEVERITY[a.level], a.text.encode("ascii", "replace"))

    def notice(self, n) -> None:
        """A state of the link the user must see now (events.Notice), as a WARNING STATUSTEXT."""
        self._send("statustext_send", mavlink.MAV_SEVERITY_WARNING, n.text[:50].encode("ascii", "replace"))

    wants_messages = False  # the inputs are the vehicle's own: nothing to send back

    def message(self, m: InputMessage) -> None:
        pass

    def close(self, summary: dict) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close({})
