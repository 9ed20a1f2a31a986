"""The vehicle a ULog is of, as the log tells it: its Heartbeats (MAV_TYPE from ``vehicle_status`` or
inferred from the rotors, the arming state and its changes), the faults the log records
(:class:`FaultEvent`), and :class:`UlogInfo`, what a log is as read. As in :mod:`.topics`, a builder
is handed the :class:`~.source.UlogSource` (``usource``) whose topics used it records.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..records import Heartbeat, Raw, Record
from .topics import _P_HB, _P_HB0, _motor_channels, _Stream

log = logging.getLogger("mavhealth.ingest.ulog")  # one logger for the package, as before its split

MAV_AUTOPILOT_PX4 = 12
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
ARMING_STATE_ARMED = 2
VEHICLE_TYPE_ROTARY_WING = 1
MAV_TYPE_BY_ROTORS = {4: 2, 6: 13, 8: 14}  # QUADROTOR, HEXAROTOR, OCTOROTOR
MAV_CMD_INJECT_FAILURE = 420
HEARTBEAT_PERIOD_US = 1_000_000
FAULT_TEXT = re.compile(r"\bfault|\bfailure", re.IGNORECASE)


class FaultEvent(NamedTuple):
    """A fault the log itself records: ``t_s`` on the records' clock (``timestamp / 1e6``) and a text
    that starts with where it was found (``rfly_ctrl_lxl:``, ``vehicle_command:``, ``log:``)."""

    t_s: float
    text: str


@dataclass(frozen=True)
class UlogInfo:
    """What a log is, as read: metadata, the topics used and their rates, arming changes, faults."""

    path: str
    sys_name: str
    ver_hw: str
    ver_sw: str
    t_start_us: int
    t_end_us: int
    topics: dict  # topic used → (samples, mean rate in Hz)
    rate_source: str  # where Attitude's body rates come from
    output_source: str  # "actuator_outputs" or "actuator_motors" (or "" when neither)
    output_scale: str  # "pwm" (passed on) or "normalised" (converted to µs)
    mav_type: int
    arming_changes: tuple  # ((t_s, armed), ...) with the log's first state first
    fault_events: tuple  # FaultEvent, by time
    file_corruption: bool
    dropouts: int
    truncated: bool
    sys_uuid: str = ""  # the flight controller's unique id (info field sys_uuid), "" if the log has none

    @property
    def duration_s(self) -> float:
        return (self.t_end_us - self.t_start_us) / 1e6

    @property
    def fault_injection_s(self) -> float | None:
        """The first recorded fault injection (RflyMAD ``rfly_ctrl_lxl`` or PX4 MAV_CMD_INJECT_FAILURE),
        None if the log records none. Log messages that mention a fault are not injections."""
        for ev in self.fault_events:
            if ev.text.startswith(("rfly_ctrl_lxl:", "vehicle_command:")) and "cleared" not in ev.text:
                return ev.t_s
        return None


def _heartbeats(usource, topics: dict, params: dict[str, float], t_first: int, t_start: int, t_end: int,
                n_data: int) -> tuple[int, list[_Stream], list[tuple[float, bool]]]:
    vs = topics.get("vehicle_status")
    if vs is not None and "arming_state" in vs:
        ts = vs["timestamp"].astype(np.int64)
        state = vs["arming_state"].astype(np.int64)
        armed = state == ARMING_STATE_ARMED
        name, state_field = "vehicle_status", "arming_state"
    elif "actuator_armed" in topics:
        aa = topics["actuator_armed"]
        ts = aa["timestamp"].astype(np.int64)
        state = aa["armed"].astype(np.int64)
        armed = state.astype(bool)
        name, state_field = "actuator_armed", "armed"
        log.warning("%s: no vehicle_status.arming_state; arming from actuator_armed", usource.path.name)
    else:
        log.warning("%s: neither vehicle_status nor actuator_armed: no Heartbeat records", usource.path.name)
        return 0, [], []
    if vs is not None and "system_type" in vs:
        mav_types = vs["system_type"].astype(np.int64)
        if name != "vehicle_status":
            mav_types = np.full(len(ts), int(mav_types[0]), dtype=np.int64)
    else:
        mav_types = np.full(len(ts), _infer_mav_type(vs, topics, params), dtype=np.int64)
    usource._used.add(name)
    changes = (np.flatnonzero(armed[1:] != armed[:-1]) + 1).astype(np.int64)
    t0 = max(t_first, int(t_start))
    n_ticks = max(0, min((t_end - t0) // HEARTBEAT_PERIOD_US, n_data))
    ticks = t0 + HEARTBEAT_PERIOD_US * np.arange(1, n_ticks + 1, dtype=np.int64)
    tick_src = np.clip(np.searchsorted(ts, ticks, side="right") - 1, 0, None)
    at = np.concatenate([[t_first], ts[changes], ticks]).astype(np.int64)
    src = np.concatenate([[0], changes, tick_src]).astype(np.int64)
    armed_l, state_l, type_l, ts_l = armed.tolist(), state.tolist(), mav_types.tolist(), ts.tolist()
    at_l, src_l = at.tolist(), src.tolist()

    def make(i: int) -> tuple[Record, Raw]:
        k = src_l[i]
        a = armed_l[k]
        raw = {"timestamp": at_l[i], "sample_timestamp": ts_l[k], state_field: state_l[k],
               "system_type": type_l[k]}
        return (Heartbeat(type_l[k], MAV_AUTOPILOT_PX4, a, MAV_STATE_ACTIVE if a else MAV_STATE_STANDBY),
                Raw(name, raw))

    first, rest = np.array([0]), np.arange(1, len(at))
    streams = [_Stream(at[first], _P_HB0, lambda i: make(0)),
               _Stream(at[rest], _P_HB, lambda i: make(i + 1))]
    arming = [(t_first / 1e6, armed_l[0])]
    arming += [(ts_l[k] / 1e6, armed_l[k]) for k in changes.tolist()]
    return int(type_l[0]), streams, arming

def _infer_mav_type(vs, topics: dict, params: dict[str, float]) -> int:
    if "MAV_TYPE" in params:
        return int(params["MAV_TYPE"])
    if vs is None or "vehicle_type" not in vs or int(vs["vehicle_type"][0]) != VEHICLE_TYPE_ROTARY_WING:
        return 0  # MAV_TYPE_GENERIC: the pipeline says it cannot model it
    n = int(params.get("CA_ROTOR_COUNT", 0))
    if not n:
        n = len(_motor_channels(params) or {})
    if not n and "actuator_motors" in topics:
        m = topics["actuator_motors"]
        n = sum(1 for i in range(12) if f"control[{i}]" in m and np.isfinite(m[f"control[{i}]"]).any())
    return MAV_TYPE_BY_ROTORS.get(n, 0)


def _faults(usource, ulog, topics: dict) -> list[FaultEvent]:
    """Faults the log records: RflyMAD's ``rfly_ctrl_lxl``, PX4's MAV_CMD_INJECT_FAILURE, and logged
    messages that mention a fault or failure.

    ``rfly_ctrl_lxl`` (RflySim's fault-injection topic, 10 Hz) is all zeros until the injection; then
    ``index`` is the test case (the log's name: 1000000000), ``id`` the RflySim fault key (123450 =
    motor fault), ``mode`` 1, and ``controls[]`` the fault parameters (for a motor fault, the health
    factor of each motor, 0 = no thrust, 1 = healthy). An event is every change of that row; the
    first one not all zero is the injection.
    """
    events: list[FaultEvent] = []
    d = topics.get("rfly_ctrl_lxl")
    if d is not None:
        usource._used.add("rfly_ctrl_lxl")
        names = [n for n in ("index", "id", "mode") if n in d]
        ctrl = sorted((n for n in d if n.startswith("controls[")), key=lambda n: int(n[9:-1]))
        rows = np.column_stack([d[n].astype(float) for n in names + ctrl]) if names + ctrl else None
        if rows is not None and len(rows):
            prev = np.zeros(rows.shape[1])
            for i in range(len(rows)):
                r = rows[i]
                if np.array_equal(r, prev, equal_nan=True):
                    continue
                t_s = int(d["timestamp"][i]) / 1e6
                if not np.any(r != 0):
                    events.append(FaultEvent(t_s, "rfly_ctrl_lxl: cleared (all zero)"))
                else:
                    head = " ".join(f"{n}={_num(v)}" for n, v in zip(names, r[:len(names)], strict=True))
                    c = r[len(names):]
                    nz = np.flatnonzero(c)
                    shown = ", ".join(_num(v) for v in c[:nz[-1] + 1]) if nz.size else ""
                    events.append(FaultEvent(t_s, f"rfly_ctrl_lxl: {head} controls=[{shown}]"))
                prev = r
    vc = topics.get("vehicle_command")
    if vc is not None and "command" in vc:
        for i in np.flatnonzero(vc["command"].astype(np.int64) == MAV_CMD_INJECT_FAILURE).tolist():
            what = " ".join(f"{label}={_num(float(vc[f'param{j}'][i]))}" for j, label in
                            ((1, "unit"), (2, "type"), (3, "instance")) if f"param{j}" in vc)
            events.append(FaultEvent(int(vc["timestamp"][i]) / 1e6,
                                     f"vehicle_command: MAV_CMD_INJECT_FAILURE {what}".rstrip()))
    for m in ulog.logged_messages:
        if FAULT_TEXT.search(m.message):
            events.append(FaultEvent(int(m.timestamp) / 1e6, f"log: {m.message.strip()}"))
    events.sort(key=lambda e: e.t_s)
    return events


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"
