"""Hostile-link probes: simulator tlogs with a motor fault, rewritten the way real links and vehicles differ
from the simulator, replayed like ``mavhealth replay`` (and, for the flood, streamed to ``mavhealth listen``).

    python -m bench.link_faults          # every probe, 2 seeds, 3-6 min, 2 cores: bench/results/link_faults.*
    python -m bench.link_faults --quick  # 14 cases (every probe), 1 seed, < 2 min: link_faults_quick.*

Each probe starts from ``python -m sitl_stub --fast --tlog`` (takeoff-hover-land, 60 s, fault
``1:step:0.4@35``, seed S; a healthy flight of seed S + 500 where a second flight or vehicle is needed),
reads it with pymavlink, rewrites it (messages re-encoded with a ``pymavlink.dialects.v20.ardupilotmega``
``MAVLink`` whose srcSystem / srcComponent / seq are set per message: every sender keeps its own sequence
numbers, and a sender whose stream we shorten or lengthen is renumbered, so that only a lossy link shows
sequence gaps) and writes it as a tlog (8-byte big-endian µs timestamp + packet). Probes (each one a silent
miss or a false alarm waiting to happen):

1. companion heartbeat: a 1 Hz HEARTBEAT from the same system, component 196, disarmed, autopilot
   MAV_AUTOPILOT_GENERIC — type QUADROTOR, type ONBOARD_CONTROLLER, and ONBOARD_CONTROLLER heard first;
2. gimbal attitude: ATTITUDE from component 154 (the gimbal's own, a slow ±30° pan tilted 17° down) at
   50 Hz on the vehicle's clock and at 10 Hz on the gimbal's own clock (booted 4 s after the autopilot);
3. SERVO17_FUNCTION = 33 as a PARAM_VALUE at 25 s (before the fault), from the autopilot and from the gimbal;
4. 4,270 s of uptime at the start of the log: every time_boot_ms / time_usec shifted, SERVO_OUTPUT_RAW's
   uint32 time_usec wraps at 24.97 s of the log, the fault comes 10 s after the wrap;
5. stream stop: ATTITUDE stops at 45 s (after the fault) or at 25 s (before it; the rest goes on);
   stream slows: ATTITUDE at 2 Hz from 25 s to 45 s (the fault at 35 s is named once it is back), or
   at 3 Hz from 25 s to the end (the fault cannot be seen: it meets when the slow stream is reported);
6. reboot: a healthy flight, then time_boot_ms back to 0 after a heartbeat gap, then the faulted flight —
   after landing (5 s gap) and in flight (a brownout at 20 s, 3 s gap);
7. flood: the tlog sent over UDP loopback at 2,500 and 10,000 msg/s to ``mavhealth listen
   udpin:127.0.0.1:PORT`` (a subprocess; the sender is a thread paced on time.monotonic, bounded in count
   and time); the listener's decoded count against the packets sent;
8. two vehicles: a healthy vehicle (sysid 2) whose HEARTBEAT comes first, interleaved with the faulted
   one (sysid 1), which the user meant: with ``--sysid 1`` and with no flag;
9. PWM: motor 3 (healthy) at 2000 µs for 0.3 s; 5 all-0 and 5 all-65535 SERVO_OUTPUT_RAW frames; 5 % of
   the frames with one random motor at 2000 µs; SERVO_OUTPUT_RAW.time_usec stuck at 0.

Plus the unmodified flight (the control). Each case is replayed twice: ``mavhealth.runner.run(TlogSource,
HealthMonitor(), ...)`` in-process (to time every alert by the tlog record that raised it, which stays
right across the time rewrites and reboots), and ``python -m mavhealth replay`` as a subprocess (exit code,
printed lines, summary JSON; its alerts are checked to be the same).

Per case: **fault named** — the first warning/critical of the run is on the faulted motor (1), at or after
the fault (delay from the fault); **false alerts** — warnings/criticals on another motor, or on motor 1
before the fault; **reported** — what the user is told about the oddity, in what the CLI prints as notes,
verdict reason, ``input:`` lines (bad messages, reading stopped) or on stderr (the summary's ``input.gaps``
is shown but is not printed by the CLI, so it does not count); "n/a" where there is nothing to report.
**Meets**: fault named, 0 false alerts and, where something is lost or odd, reported. Three exceptions: with
ATTITUDE stopped before the fault, the fault cannot be seen — it meets when it is not called healthy
without a note; two vehicles without ``--sysid`` meets when the run says which vehicles are on the link;
the 10,000 msg/s flood meets, as the issue says, when it keeps up or the loss is reported and the verdict
is not healthy (the estimate marked unreliable).
The current code is expected to fail several cases: this bench shows which.
"""

from __future__ import annotations

import bisect
import heapq
import json
import logging
import math
import os
import random
import re
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav2  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from bench._common import REPO as ROOT  # noqa: E402
from bench._common import add_out, parser, start  # noqa: E402
from mavhealth.events import Alert  # noqa: E402
from mavhealth.ingest.sources import TlogSource  # noqa: E402
from mavhealth.pipeline import HealthMonitor, MonitorConfig  # noqa: E402
from mavhealth.runner import run  # noqa: E402
from sitl_stub.__main__ import main as sim_main  # noqa: E402

MISSION, DURATION_S = "takeoff-hover-land", 60.0
MOTOR, T_FAULT_S, LOSS = 1, 35.0, 0.4
FAULT = f"{MOTOR}:step:{LOSS:g}@{T_FAULT_S:g}"
HEALTHY_SEED_OFFSET = 500
SEEDS_FULL, SEEDS_QUICK = (3, 4), (3,)
AUTOPILOT = (1, 1)
COMPANION_COMPID, GIMBAL_COMPID = 196, mav2.MAV_COMP_ID_GIMBAL
UINT32 = 1 << 32
UPTIME_OFFSET_MS = 4_270_000  # SERVO_OUTPUT_RAW.time_usec wraps 24.967 s into the log
FLOOD_RATES = (2500, 10000)


# --- tlog records ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rec:
    """One tlog record: its µs stamp, the message, its sender and sequence number; ``raw`` the original
    packet (None once anything of it changed: it is then re-encoded)."""

    t_us: int
    msg: object
    sysid: int
    compid: int
    seq: int
    raw: bytes | None = None

    @property
    def type(self) -> str:
        return self.msg.get_type()

    @property
    def sender(self) -> tuple[int, int]:
        return self.sysid, self.compid


def read_tlog(path) -> list[Rec]:
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    try:
        while (m := conn.recv_msg()) is not None:
            if m.get_type() == "BAD_DATA":
                continue
            out.append(Rec(int(round(m._timestamp * 1e6)), m, m.get_srcSystem(), m.get_srcComponent(),
                           m.get_seq(), bytes(m.get_msgbuf())))
    finally:
        conn.close()
    return out


def packet(r: Rec, mav=None) -> bytes:
    if r.raw is not None:
        return r.raw
    mav = mav or mav2.MAVLink(None)
    mav.srcSystem, mav.srcComponent, mav.seq = r.sysid, r.compid, r.seq
    return bytes(r.msg.pack(mav))


def write_tlog(path, recs: list[Rec]) -> None:
    mav = mav2.MAVLink(None)
    with open(path, "wb") as fh:
        for r in recs:
            fh.write(int(r.t_us).to_bytes(8, "big") + packet(r, mav))


def new_msg(name: str, **fields):
    return getattr(mav2, f"MAVLink_{name.lower()}_message")(**fields)


def edit(r: Rec, **fields) -> Rec:
    """The record with some fields of its message changed (same sender and seq)."""
    m = r.msg
    vals = {f: fields.get(f, getattr(m, f)) for f in m.get_fieldnames()}
    return replace(r, msg=type(m)(**vals), raw=None)


def merge(*streams: list[Rec]) -> list[Rec]:
    """Records of several streams in stamp order (ties: the earlier stream's record first)."""
    return list(heapq.merge(*streams, key=lambda r: r.t_us))


def renumber(recs: list[Rec], sender: tuple[int, int]) -> list[Rec]:
    """``sender``'s sequence numbers made contiguous from its first (a sender that sent more or fewer
    messages: no sequence gap a link did not cause)."""
    out, seq = [], None
    for r in recs:
        if r.sender == sender:
            seq = r.seq if seq is None else (seq + 1) % 256
            if r.seq != seq:
                r = replace(r, seq=seq, raw=None)
        out.append(r)
    return out


def log_s(recs: list[Rec], t_us: int) -> float:
    return (t_us - recs[0].t_us) / 1e6


# --- the probes: builders ----------------------------------------------------------------------------
# builder(fault_recs, healthy_recs, **params) -> (records, info); info["fault_t_us"] is the tlog stamp
# of the fault's onset, the rest says what was done (checked by tests/test_bench_link_faults.py).


def _fault_t_us(recs: list[Rec], start_us: int | None = None) -> int:
    return (recs[0].t_us if start_us is None else start_us) + int(T_FAULT_S * 1e6)


def build_control(fault, healthy):
    return list(fault), {"fault_t_us": _fault_t_us(fault)}


def build_companion(fault, healthy, mav_type: int = mav2.MAV_TYPE_QUADROTOR, first: bool = False):
    t0, t1 = fault[0].t_us, fault[-1].t_us
    start = t0 - 300_000 if first else t0 + 500_000
    hbs, seq, t = [], 0, start
    while t <= t1:
        m = new_msg("HEARTBEAT", type=mav_type, autopilot=mav2.MAV_AUTOPILOT_GENERIC, base_mode=0,
                    custom_mode=0, system_status=mav2.MAV_STATE_ACTIVE, mavlink_version=3)
        hbs.append(Rec(t, m, 1, COMPANION_COMPID, seq % 256))
        seq, t = seq + 1, t + 1_000_000
    recs = merge(hbs, fault) if first else merge(fault, hbs)
    return recs, {"fault_t_us": _fault_t_us(fault), "heartbeats": len(hbs), "mav_type": mav_type}


def build_gimbal(fault, healthy, hz: float = 50.0, clock_offset_ms: int = 7):
    """The gimbal's own ATTITUDE: a slow pan (yaw ±0.5 rad, period 20 s), pitch −0.3 rad, on its clock."""
    t0, t1 = fault[0].t_us, fault[-1].t_us
    period_us = int(round(1e6 / hz))
    out, seq, t = [], 0, t0 + 3000
    w = 2 * math.pi / 20.0
    while t <= t1:
        s = (t - t0) / 1e6
        boot_ms = int(s * 1000) + clock_offset_ms
        if boot_ms >= 0:
            m = new_msg("ATTITUDE", time_boot_ms=boot_ms, roll=0.0, pitch=-0.3, yaw=0.5 * math.sin(w * s),
                        rollspeed=0.0, pitchspeed=0.0, yawspeed=0.5 * w * math.cos(w * s))
            out.append(Rec(t, m, 1, GIMBAL_COMPID, seq % 256))
            seq += 1
        t += period_us
    return merge(fault, out), {"fault_t_us": _fault_t_us(fault), "attitudes": len(out), "hz": hz,
                               "clock_offset_ms": clock_offset_ms}


def build_param(fault, healthy, compid: int = 1, at_s: float = 25.0):
    """PARAM_VALUE SERVO17_FUNCTION = 33 (Motor1) at ``at_s``, from ``compid`` of system 1."""
    t_us = fault[0].t_us + int(at_s * 1e6)
    i = bisect.bisect_right([r.t_us for r in fault], t_us)
    params = [r for r in fault if r.type == "PARAM_VALUE"]
    count = (params[0].msg.param_count + 1) if params else 1
    m = new_msg("PARAM_VALUE", param_id=b"SERVO17_FUNCTION", param_value=33.0,
                param_type=mav2.MAV_PARAM_TYPE_REAL32, param_count=count, param_index=count - 1)
    if compid == AUTOPILOT[1]:  # the autopilot's one counter: the message takes the next number
        nxt = next((r.seq for r in fault[i:] if r.sender == AUTOPILOT), 0)
        recs = fault[:i] + [Rec(t_us, m, 1, compid, nxt)] + fault[i:]
        recs = renumber(recs, AUTOPILOT)
    else:
        recs = fault[:i] + [Rec(t_us, m, 1, compid, 0)] + fault[i:]
    return recs, {"fault_t_us": _fault_t_us(fault), "param_t_us": t_us, "compid": compid}


def build_uptime(fault, healthy, offset_ms: int = UPTIME_OFFSET_MS):
    out = []
    for r in fault:
        if hasattr(r.msg, "time_boot_ms"):
            r = edit(r, time_boot_ms=(r.msg.time_boot_ms + offset_ms) % UINT32)
        elif r.type == "SERVO_OUTPUT_RAW":
            r = edit(r, time_usec=(r.msg.time_usec + offset_ms * 1000) % UINT32)
        out.append(r)
    wrap_log_s = (UINT32 - offset_ms * 1000) / 1e6
    return out, {"fault_t_us": _fault_t_us(fault), "offset_ms": offset_ms, "wrap_log_s": wrap_log_s}


def build_stream_stop(fault, healthy, stop_s: float = 45.0, msg_type: str = "ATTITUDE"):
    t_stop = fault[0].t_us + int(stop_s * 1e6)
    recs = [r for r in fault if not (r.type == msg_type and r.t_us >= t_stop)]
    dropped = len(fault) - len(recs)
    return renumber(recs, AUTOPILOT), {"fault_t_us": _fault_t_us(fault), "stop_t_us": t_stop,
                                       "dropped": dropped}


def build_stream_slow(fault, healthy, from_s: float = 25.0, to_s: float | None = 45.0, hz: float = 2.0):
    """ATTITUDE thinned to ``hz`` from ``from_s`` to ``to_s`` (None: the end); the rest goes on."""
    t_from = fault[0].t_us + int(from_s * 1e6)
    t_to = fault[0].t_us + int(to_s * 1e6) if to_s is not None else None
    recs, next_us = [], t_from
    for r in fault:
        if r.type == "ATTITUDE" and r.t_us >= t_from and (t_to is None or r.t_us < t_to):
            if r.t_us < next_us:
                continue
            next_us += int(1e6 / hz)
        recs.append(r)
    return renumber(recs, AUTOPILOT), {"fault_t_us": _fault_t_us(fault), "from_t_us": t_from,
                                       "dropped": len(fault) - len(recs)}


def build_reboot(fault, healthy, first_s: float | None = None, gap_s: float = 5.0):
    """``healthy`` (to ``first_s``, else all of it), ``gap_s`` of silence, then the faulted flight from
    boot time 0 and sequence 0 again."""
    first = healthy if first_s is None else [r for r in healthy if r.t_us < healthy[0].t_us + first_s * 1e6]
    start = first[-1].t_us + int(gap_s * 1e6)
    shift = start - fault[0].t_us
    second = [replace(r, t_us=r.t_us + shift) for r in fault]
    return first + second, {"fault_t_us": _fault_t_us(second), "reboot_t_us": start,
                            "first_s": log_s(first, first[-1].t_us)}


def build_two_vehicles(fault, healthy, lead_us: int = 100_000):
    """``healthy`` as system 2 (its own sequence numbers), ``lead_us`` earlier, so its HEARTBEAT is first."""
    other = [replace(r, sysid=2, t_us=r.t_us - lead_us, raw=None) for r in healthy if r.sysid == 1]
    return merge(other, fault), {"fault_t_us": _fault_t_us(fault), "sysids": [2, 1]}


def _servo_edit(r: Rec, **ch) -> Rec:
    return edit(r, **ch)


def build_pwm(fault, healthy, kind: str = "max0.3", seed: int = 0):
    rng = random.Random(seed)
    t0 = fault[0].t_us
    servo_idx = [i for i, r in enumerate(fault) if r.type == "SERVO_OUTPUT_RAW"]
    recs = list(fault)
    touched = []
    if kind == "max0.3":  # motor 3 (healthy) at 2000 µs from 20.0 to 20.3 s
        for i in servo_idx:
            s = log_s(fault, fault[i].t_us)
            if 20.0 <= s < 20.3:
                recs[i] = _servo_edit(fault[i], servo3_raw=2000)
                touched.append(i)
    elif kind in ("zero", "ffff"):  # every channel 0 / 65535 in 5 single frames
        v = 0 if kind == "zero" else 65535
        for at in (12.0, 18.0, 24.0, 30.0, 38.0):
            i = next(i for i in servo_idx if log_s(fault, fault[i].t_us) >= at)
            recs[i] = _servo_edit(fault[i], **{f"servo{c}_raw": v for c in range(1, 17)})
            touched.append(i)
    elif kind == "spikes":  # 5 % of the frames in flight: one random motor at 2000 µs
        for i in servo_idx:
            if log_s(fault, fault[i].t_us) >= 5.0 and rng.random() < 0.05:
                m = rng.randint(1, 4)
                recs[i] = _servo_edit(fault[i], **{f"servo{m}_raw": 2000})
                touched.append(i)
    elif kind == "time0":
        for i in servo_idx:
            if fault[i].msg.time_usec != 0:
                recs[i] = _servo_edit(fault[i], time_usec=0)
                touched.append(i)
    else:
        raise ValueError(kind)
    return recs, {"fault_t_us": t0 + int(T_FAULT_S * 1e6), "frames": len(touched), "kind": kind}


BUILDERS = {"control": build_control, "companion": build_companion, "gimbal": build_gimbal,
            "param": build_param, "uptime": build_uptime, "stream_stop": build_stream_stop,
            "stream_slow": build_stream_slow,
            "reboot": build_reboot, "two_vehicles": build_two_vehicles, "pwm": build_pwm}

# report: None (nothing to tell), or a regex the told text must match ("bad" also accepts input.bad >= the
# frames injected); expect: "fault" (fault named) / "not healthy" (stop before the fault) / "vehicles"
R_STOP = r"ATTITUDE|stream|stopp|no longer|ended|gap"
R_REBOOT = r"reboot|boot"
R_PWM = r"PWM|SERVO_OUTPUT_RAW|servo"
R_LOSS = r"loss|lost|drop|sequence|missing|gap"
CASES = [
    # (id, probe, label, builder, params, extra CLI args, report, expect, quick)
    ("control", "0 control", "unmodified flight", "control", {}, [], None, "fault", True),
    ("companion-quad", "1 companion heartbeat",
     "compid 196 HEARTBEAT 1 Hz, GENERIC, type QUADROTOR, disarmed",
     "companion", {"mav_type": mav2.MAV_TYPE_QUADROTOR}, [], None, "fault", True),
    ("companion-onboard", "1 companion heartbeat", "compid 196, GENERIC, type ONBOARD_CONTROLLER, disarmed",
     "companion", {"mav_type": mav2.MAV_TYPE_ONBOARD_CONTROLLER}, [], None, "fault", False),
    ("companion-onboard-first", "1 companion heartbeat",
     "compid 196, ONBOARD_CONTROLLER, heard 0.3 s before the autopilot",
     "companion", {"mav_type": mav2.MAV_TYPE_ONBOARD_CONTROLLER, "first": True}, [], None, "fault", False),
    ("gimbal-50hz", "2 gimbal attitude", "compid 154 ATTITUDE 50 Hz, slow pan, vehicle clock + 7 ms",
     "gimbal", {"hz": 50.0, "clock_offset_ms": 7}, [], None, "fault", True),
    ("gimbal-10hz-own-clock", "2 gimbal attitude",
     "compid 154 ATTITUDE 10 Hz, gimbal clock (booted 4 s later)",
     "gimbal", {"hz": 10.0, "clock_offset_ms": -4000}, [], None, "fault", False),
    ("param-autopilot", "3 SERVO17_FUNCTION=33", "PARAM_VALUE from the autopilot (1/1) at 25 s",
     "param", {"compid": 1}, [], None, "fault", True),
    ("param-gimbal", "3 SERVO17_FUNCTION=33", "PARAM_VALUE from the gimbal (1/154) at 25 s",
     "param", {"compid": GIMBAL_COMPID}, [], None, "fault", False),
    ("uptime-4270s", "4 uptime 4,270 s", "times + 4,270 s; SERVO time_usec wraps at 24.97 s, fault at 35 s",
     "uptime", {}, [], None, "fault", True),
    ("attitude-stop-after-fault", "5 stream stop", "ATTITUDE stops at 45 s (fault at 35 s)",
     "stream_stop", {"stop_s": 45.0}, [], R_STOP, "fault", False),
    ("attitude-stop-before-fault", "5 stream stop", "ATTITUDE stops at 25 s (fault at 35 s, after the stop)",
     "stream_stop", {"stop_s": 25.0}, [], R_STOP, "not healthy", True),
    ("attitude-slow-2hz", "5 stream slows", "ATTITUDE at 2 Hz from 25 s to 45 s (fault at 35 s), then 50 Hz",
     "stream_slow", {"from_s": 25.0, "to_s": 45.0, "hz": 2.0}, [], R_STOP, "fault", False),
    ("attitude-slow-3hz-to-end", "5 stream slows", "ATTITUDE at 3 Hz from 25 s to the end (fault at 35 s)",
     "stream_slow", {"from_s": 25.0, "to_s": None, "hz": 3.0}, [], R_STOP, "not healthy", True),
    ("reboot-after-landing", "6 reboot", "healthy 60 s flight, 5 s silence, reboot, faulted flight",
     "reboot", {"gap_s": 5.0}, [], R_REBOOT, "fault", True),
    ("reboot-in-flight", "6 reboot", "healthy flight cut at 20 s (brownout), 3 s silence, faulted flight",
     "reboot", {"first_s": 20.0, "gap_s": 3.0}, [], R_REBOOT, "fault", False),
    ("two-vehicles-sysid1", "8 two vehicles", "healthy sysid 2 heard first; --sysid 1",
     "two_vehicles", {}, ["--sysid", "1"], None, "fault", False),
    ("two-vehicles-noflag", "8 two vehicles", "healthy sysid 2 heard first; no --sysid",
     "two_vehicles", {}, [], "vehicles", "vehicles", True),
    ("pwm-motor3-2000us-0.3s", "9 PWM", "motor 3 (healthy) at 2000 µs for 0.3 s at 20 s",
     "pwm", {"kind": "max0.3"}, [], None, "fault", True),
    ("pwm-all-0", "9 PWM", "5 SERVO_OUTPUT_RAW frames all 0 (12-38 s)",
     "pwm", {"kind": "zero"}, [], "bad", "fault", True),
    ("pwm-all-65535", "9 PWM", "5 SERVO_OUTPUT_RAW frames all 65535 (12-38 s)",
     "pwm", {"kind": "ffff"}, [], "bad", "fault", False),
    ("pwm-spikes-5pct", "9 PWM", "5 % of frames: one random motor at 2000 µs",
     "pwm", {"kind": "spikes"}, [], None, "fault", True),
    ("pwm-time0", "9 PWM", "SERVO_OUTPUT_RAW.time_usec stuck at 0",
     "pwm", {"kind": "time0"}, [], R_PWM, "fault", True),
]
FLOOD_CASES = [(f"flood-{r}", "7 flood", f"UDP loopback at {r:,} msg/s to mavhealth listen", r)
               for r in FLOOD_RATES]


def all_cases(quick: bool, seeds: tuple[int, ...] | None = None) -> list[dict]:
    seeds = seeds or (SEEDS_QUICK if quick else SEEDS_FULL)
    out = []
    for seed in seeds:
        for cid, probe, label, builder, params, cli, report, expect, in_quick in CASES:
            if quick and not in_quick:
                continue
            out.append({"id": cid, "run": f"{cid}-s{seed}", "probe": probe, "label": label,
                        "builder": builder, "params": params, "cli": cli, "report": report, "expect": expect,
                        "seed": seed})
        for cid, probe, label, rate in FLOOD_CASES:
            out.append({"id": cid, "run": f"{cid}-s{seed}", "probe": probe, "label": label,
                        "builder": "flood", "params": {"rate": rate}, "cli": [], "report": R_LOSS,
                        "expect": "fault" if rate < 10000 else "fault or unreliable", "seed": seed})
    return out


# --- simulator flights ---------------------------------------------------------------------------------
def sim_args(seed: int, tlog, fault: bool = True) -> list[str]:
    args = ["--fast", "--tlog", str(tlog), "--mission", MISSION, "--duration", f"{DURATION_S:g}",
            "--seed", str(seed), "-q"]
    return args + (["--fault", FAULT] if fault else [])


def base_tlogs(seed: int, tmp: Path) -> tuple[Path, Path]:
    """The faulted flight and the healthy one of ``seed`` (made once per directory)."""
    f, h = tmp / f"fault-s{seed}.tlog", tmp / f"healthy-s{seed}.tlog"
    for path, faulted, s in ((f, True, seed), (h, False, seed + HEALTHY_SEED_OFFSET)):
        if not path.exists():
            part = path.with_suffix(".part")
            if sim_main(sim_args(s, part, faulted)) != 0:
                raise RuntimeError(f"the simulator failed on seed {s}")
            part.rename(path)
    return f, h


def build_case(case: dict, tmp: Path) -> tuple[Path, dict]:
    fpath, hpath = base_tlogs(case["seed"], tmp)
    fault = read_tlog(fpath)
    healthy = read_tlog(hpath) if case["builder"] in ("reboot", "two_vehicles") else []
    recs, info = BUILDERS[case["builder"]](fault, healthy, **case["params"])
    out = tmp / f"{case['run']}.tlog"
    write_tlog(out, recs)
    info = {**info, "t0_us": recs[0].t_us, "records": len(recs)}
    return out, info


# --- judging ---------------------------------------------------------------------------------------------
def _alarms(alerts: list[dict]) -> list[dict]:
    return [a for a in alerts if a["level"] != "ok"]


def judge(case: dict, alerts: list[dict], fault_log_s: float, summary: dict, told: str,
          lost: bool | None) -> dict:
    """alerts: dicts with log_s (time into the probe's log), motor, level, text."""
    alarms = _alarms(alerts)
    false = [a for a in alarms if a["motor"] != MOTOR or a["log_s"] < fault_log_s - 1e-6]
    mine = [a for a in alarms if a["motor"] == MOTOR and a["log_s"] >= fault_log_s - 1e-6]
    named = bool(alarms) and alarms[0] in mine
    delay = round(mine[0]["log_s"] - fault_log_s, 2) if named else None
    rep, need = case["report"], None
    if rep is None or (rep == R_LOSS and not lost):
        reported = None  # nothing to report
    elif rep == "bad":
        need = case.get("frames", 1)
        reported = (summary.get("input", {}).get("bad") or 0) >= need or bool(re.search(R_PWM, told, re.I))
    elif rep == "vehicles":
        reported = bool(re.search(r"(vehicle|system|sysid)[^\n]*\b1\b", told, re.I)
                        and re.search(r"(vehicle|system|sysid)[^\n]*\b2\b", told, re.I)
                        and re.search(r"vehicles|systems|sysids|both|other", told, re.I))
    else:
        reported = bool(re.search(rep, told, re.I))
    verdict = summary.get("verdict", "not judged")
    if case["expect"] == "fault":
        meets = named and not false and reported is not False
    elif case["expect"] == "fault or unreliable":  # the issue: "the loss is reported and the estimate
        # marked unreliable, or it keeps up"
        meets = not false and ((named and reported is not False) or (bool(reported) and verdict != "healthy"))
    elif case["expect"] == "not healthy":
        meets = not false and not (verdict == "healthy" and not reported)
    else:  # "vehicles"
        meets = not false and bool(reported)
    return {"named": named, "delay_s": delay, "false_alerts": len(false),
            "false": [f"{a['log_s']:.2f} {a['text']}" for a in false][:10],
            "first_alert": f"{alarms[0]['log_s']:.2f} {alarms[0]['text']}" if alarms else None,
            "reported": reported, "meets": bool(meets)}


def told_text(summary: dict, stdout: str, stderr: str) -> str:
    """What the user is told about the input, beyond the per-motor table."""
    lines = [*summary.get("notes", []), summary.get("verdict_reason", "")]
    lines += [ln for ln in stdout.splitlines() if ln.startswith(("input:", "note:", "vehicle", "mavhealth"))]
    lines += [ln for ln in stderr.splitlines() if ln.strip()]
    return "\n".join(lines)


def _shorten(s: str, n: int = 110) -> str:
    s = " ".join(s.split())
    return s if len(s) <= n else s[: n - 1] + "…"


# --- replays -----------------------------------------------------------------------------------------------
class _Tracked:
    """A source that remembers the tlog stamp of the last message it yielded."""

    def __init__(self, src):
        self.src, self.stats, self.last_ts = src, src.stats, None

    def __iter__(self):
        for rec, raw in self.src:
            self.last_ts = self.src.stamp_s
            yield rec, raw

    def progress(self) -> float:
        return self.src.progress()


def replay_inproc(tlog: Path, t0_us: int, sysid: int | None) -> tuple[list[dict], dict, str | None]:
    src = _Tracked(TlogSource(tlog))
    alerts: list[dict] = []

    def on_event(ev, mon) -> None:
        if isinstance(ev, Alert):
            alerts.append({"log_s": round(src.last_ts - t0_us / 1e6, 3), "t_s": ev.t_s, "motor": ev.motor,
                           "level": ev.level, "text": ev.text})

    mon = HealthMonitor(None, MonitorConfig(sysid=sysid))
    try:
        summary, err = run(src, mon, lambda m: [], str(tlog), on_event=on_event), None
    except Exception as exc:  # an InputError the CLI turns into exit 2
        summary, err = {}, f"{type(exc).__name__}: {exc}"
    return alerts, summary, err


def replay_cli(tlog: Path, extra: list[str], out: Path) -> dict:
    summ = out / f"{tlog.stem}.summary.json"
    cmd = [sys.executable, "-m", "mavhealth", "replay", str(tlog), "--logs", str(out), "--summary", str(summ),
           *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    summary = json.loads(summ.read_text()) if summ.exists() else {}
    return {"rc": p.returncode, "stdout": p.stdout, "stderr": p.stderr, "summary": summary}


def one(case: dict, tmp: str) -> dict:
    tmp = Path(tmp)
    t0 = time.perf_counter()
    tlog, info = build_case(case, tmp)
    case = {**case, "frames": info.get("frames", 1)}
    t1 = time.perf_counter()
    sysid = int(case["cli"][1]) if "--sysid" in case["cli"] else None
    alerts, summary_in, err = replay_inproc(tlog, info["t0_us"], sysid)
    cli = replay_cli(tlog, case["cli"], tmp / "out")
    t2 = time.perf_counter()
    if case.get("keep"):
        Path(case["keep"]).mkdir(parents=True, exist_ok=True)
        os.replace(tlog, Path(case["keep"]) / tlog.name)
    else:
        os.remove(tlog)
    summary = cli["summary"] or summary_in
    fault_log_s = (info["fault_t_us"] - info["t0_us"]) / 1e6
    told = told_text(summary, cli["stdout"], cli["stderr"] + (f"\n{err}" if err else ""))
    j = judge(case, alerts, fault_log_s, summary, told, None)
    cli_alerts = [(a["t_s"], a["motor"], a["level"], a["text"]) for a in summary.get("alerts", [])]
    same = cli_alerts == [(round(a["t_s"], 4), a["motor"], a["level"], a["text"]) for a in alerts]
    return {**case, **j, "info": {k: v for k, v in info.items() if k != "t0_us"}, "fault_log_s": fault_log_s,
            "alerts": alerts, "exit_code": cli["rc"], "verdict": summary.get("verdict", "not judged"),
            "verdict_reason": summary.get("verdict_reason"), "notes": summary.get("notes", []),
            "input": summary.get("input", {}), "stderr": cli["stderr"].strip()[-500:], "inproc_error": err,
            "cli_alerts_same": same, "told": told, "build_s": round(t1 - t0, 2),
            "replay_s": round(t2 - t1, 2)}


# --- the flood: UDP loopback to mavhealth listen --------------------------------------------------------
def send_paced(sock, addr, packets: list[bytes], rate: float, max_s: float) -> dict:
    """Send ``packets`` to ``addr`` at ``rate`` per second (paced on time.monotonic), at most ``max_s``."""
    t0 = time.monotonic()
    sent = errors = 0
    for i, pkt in enumerate(packets):
        due = t0 + i / rate
        while (now := time.monotonic()) < due:
            time.sleep(min(due - now, 0.002))
        if now - t0 > max_s:
            break
        try:
            sock.sendto(pkt, addr)
            sent += 1
        except OSError:
            errors += 1
    return {"sent": sent, "send_errors": errors, "send_s": round(time.monotonic() - t0, 3)}


def _udp_bound(port: int) -> bool:
    """Whether something is bound to UDP ``port`` (from /proc/net/udp; nothing is sent or bound)."""
    hexport = f":{port:04X}"
    try:
        with open("/proc/net/udp") as fh:
            return any(line.split()[1].endswith(hexport) for line in fh.readlines()[1:])
    except OSError:
        return False


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def flood(case: dict, tmp: str) -> dict:
    import socket

    tmp = Path(tmp)
    fpath, _ = base_tlogs(case["seed"], tmp)
    recs = read_tlog(fpath)
    packets = [packet(r) for r in recs]
    rate = case["params"]["rate"]
    send_s = len(packets) / rate
    port = _free_port()
    out = tmp / "out"
    summ = out / f"{case['run']}.summary.json"
    duration = send_s + 10.0
    cmd = [sys.executable, "-m", "mavhealth", "listen", f"udpin:127.0.0.1:{port}",
           "--duration", f"{duration:.1f}", "--no-send", "--logs", str(out), "--name", case["run"],
           "--summary", str(summ)]
    load = round(os.getloadavg()[0], 2)  # other work on the machine makes the listener lose more
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    sent: dict = {}
    try:
        deadline = time.monotonic() + 30.0
        while not _udp_bound(port) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        time.sleep(0.2)  # bound, and in its receive loop
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            th = threading.Thread(daemon=True, target=lambda: sent.update(
                send_paced(sock, ("127.0.0.1", port), packets, rate, send_s + 5.0)))
            th.start()
            th.join(timeout=send_s + 10.0)
        finally:
            sock.close()
        stdout, stderr = proc.communicate(timeout=duration + 60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    t1 = time.perf_counter()
    summary = json.loads(summ.read_text()) if summ.exists() else {}
    inp = summary.get("input", {})
    decoded = (inp.get("messages") or 0) + (inp.get("bad") or 0)  # every packet sent is of a type it uses
    lost = decoded < sent.get("sent", len(packets))
    alerts = [{"log_s": a["t_s"], **a} for a in summary.get("alerts", [])]  # vehicle time = log time here
    told = told_text(summary, stdout, stderr)
    j = judge(case, alerts, T_FAULT_S, summary, told, lost)
    return {**case, **j, "info": {"rate_msg_s": rate, "packets": len(packets), **sent, "decoded": decoded,
                                  "listen_duration_s": round(duration, 2), "loadavg_1min": load},
            "fault_log_s": T_FAULT_S, "alerts": alerts, "exit_code": proc.returncode,
            "verdict": summary.get("verdict", "not judged"), "verdict_reason": summary.get("verdict_reason"),
            "notes": summary.get("notes", []), "input": inp, "stderr": stderr.strip()[-500:],
            "inproc_error": None, "cli_alerts_same": None, "told": told, "build_s": 0.0,
            "replay_s": round(t1 - t0, 2)}


# --- the run and the report ------------------------------------------------------------------------------
def _init_worker() -> None:
    threadpool_limits(1)
    logging.getLogger("mavhealth").setLevel(logging.ERROR)  # the CLI run prints (and keeps) its warnings


def run_cases(cases: list[dict], jobs: int, tmp: str, verbose: bool = True) -> list[dict]:
    rows: dict[str, dict] = {}
    replays = [c for c in cases if c["builder"] != "flood"]
    floods = [c for c in cases if c["builder"] == "flood"]
    with ProcessPoolExecutor(max_workers=jobs, initializer=_init_worker) as pool:
        seeds = sorted({c["seed"] for c in cases})
        for fut in [pool.submit(base_tlogs, s, Path(tmp)) for s in seeds]:
            fut.result()
        futures = {pool.submit(one, c, tmp): c["run"] for c in replays}
        for fut in as_completed(futures):
            r = fut.result()
            rows[r["run"]] = r
            if verbose:
                print(f"[{len(rows):2d}/{len(cases)}] {_line(r)}", flush=True)
    for c in floods:  # one at a time, with nothing else running: the loss is the link's, not the load's
        r = flood(c, tmp)
        rows[r["run"]] = r
        if verbose:
            print(f"[{len(rows):2d}/{len(cases)}] {_line(r)}", flush=True)
    return [rows[c["run"]] for c in cases]


def _line(r: dict) -> str:
    return (f"{r['run']:<34s} named {'yes' if r['named'] else 'NO ':3s} false {r['false_alerts']} "
            f"verdict {r['verdict']} (exit {r['exit_code']}) reported {_rep(r['reported'])} "
            f"-> {'meets' if r['meets'] else 'FAILS'}")


def _rep(v) -> str:
    return "n/a" if v is None else ("yes" if v else "NO")


def _what_said(r: dict) -> str:
    bits = []
    inp = r["input"]
    if inp:
        bits.append("input " + ", ".join(f"{k} {json.dumps(v) if isinstance(v, dict | list) else v}"
                                         for k, v in inp.items() if v not in (None, 0, {}, [])))
    if r["builder"] == "flood":
        i = r["info"]
        bits.append(f"sent {i.get('sent', '?')}, decoded by the listener {i['decoded']}")
    extra = [n for n in r["notes"]]
    if r["inproc_error"]:
        extra.append(r["inproc_error"])
    elif r["stderr"]:
        extra.append(r["stderr"].splitlines()[-1])
    if extra:
        bits.append("notes: " + " | ".join(_shorten(n, 90) for n in extra))
    return "; ".join(bits)


def table(rows: list[dict]) -> list[str]:
    lines = ["| case | seed | fault named (delay s) | false alerts | verdict (exit) | reported | what the "
             "run says (input counts; notes / stderr) | meets |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        first = f": first {r['first_alert']}" if r["first_alert"] else ": no alert"
        named = f"yes ({r['delay_s']:.2f})" if r["named"] else "no" + first
        false = str(r["false_alerts"])
        if r["false"]:
            false += f": {_shorten('; '.join(r['false'][:3]), 70)}"
        lines.append(f"| {r['run']} | {r['seed']} | {named} | {false} | {r['verdict']} ({r['exit_code']}) | "
                     f"{_rep(r['reported'])} | {_shorten(_what_said(r), 200)} | "
                     f"{'**meets**' if r['meets'] else '**FAILS**'} |")
    return lines


def report(rows: list[dict], elapsed_s: float, quick: bool, jobs: int) -> list[str]:
    cmd = f"python -m bench.link_faults{' --quick' if quick else ''}"
    n_ok = sum(r["meets"] for r in rows)
    lines = [f"# Hostile-link probes ({'quick' if quick else 'full'})", "",
             f"Produced by `{cmd}` in {elapsed_s:.0f} s ({jobs} worker processes, {os.cpu_count()} cores). "
             f"Flights: `python -m sitl_stub --fast --tlog`, {MISSION} {DURATION_S:g} s, fault `{FAULT}`, "
             f"seeds {', '.join(str(s) for s in sorted({r['seed'] for r in rows}))} (healthy flights: seed + "
             f"{HEALTHY_SEED_OFFSET}); each rewritten as its probe says, then replayed in-process "
             "(`run(TlogSource, HealthMonitor())`, alerts timed by their tlog record) and by `python -m "
             "mavhealth replay` (exit code, notes, summary); floods streamed to `python -m mavhealth listen "
             "udpin:127.0.0.1:PORT --no-send`. Fault named: the run's first warning/critical is on motor 1 "
             "at or after the fault; false alerts: on another motor, or on motor 1 before the fault; "
             "reported: the notes, verdict reason, printed `input:` lines or stderr say what happened (n/a: "
             "nothing to report). The module docstring lists the probes and the three exceptions to "
             "\"meets\".",
             "",
             f"**{n_ok} of {len(rows)} cases meet \"fault named, 0 false alerts, loss reported\".**", ""]
    lines += table(rows)
    lines += ["", "To look at one case by hand: `python -m bench.link_faults --seeds S --keep DIR` keeps "
              "every probe's tlog, then `python -m mavhealth replay DIR/<case>.tlog` (add the case's "
              "`--sysid 1` where it has one).", "", "## Cases", ""]
    for r in rows:
        lines.append(f"- **{r['run']}** ({r['probe']}: {r['label']}): "
                     + ("meets" if r["meets"] else "FAILS") + f"; first alert {r['first_alert'] or 'none'}; "
                     f"verdict {r['verdict']} ({r['verdict_reason']}), exit {r['exit_code']}"
                     + (f"; false: {'; '.join(r['false'])}" if r["false"] else "")
                     + (f"; notes: {' | '.join(r['notes'])}" if r["notes"] else "; no note")
                     + (f"; stderr: `{_shorten(r['stderr'], 200)}`" if r["stderr"] else "")
                     + (f"; in-process: {r['inproc_error']}" if r["inproc_error"] else "")
                     + ("; the CLI's alerts differ from the in-process run's" if r["cli_alerts_same"] is False
                        else ""))
    return lines


MINE = ("bench/results/", "bench/link_faults.py", "tests/test_bench_link_faults.py")


def _git(*a: str) -> str:
    try:
        return subprocess.run(["git", "--no-optional-locks", *a], cwd=ROOT, capture_output=True, text=True,
                              timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return ""


def tree_state() -> dict:
    """The code measured: HEAD and the uncommitted changes to it, this bench's own files left out
    (read-only git: others edit the tree while the bench runs)."""
    import hashlib

    diff = _git("diff", "HEAD", "--", ".", *(f":!{m}" for m in MINE))
    changed = [ln[3:] for ln in _git("status", "--porcelain").splitlines()
               if ln.strip() and not ln[3:].startswith(MINE)]
    return {"head": _git("rev-parse", "--short", "HEAD").strip(), "changed": changed,
            "diff_sha1": hashlib.sha1(diff.encode()).hexdigest()[:12] if diff else None}


def tree_line(before: dict, after: dict) -> str:
    text = f"Code measured: HEAD {before['head']}"
    if before["changed"]:
        text += f" with uncommitted changes to {', '.join(before['changed'])}"
        text += f" (diff sha1 {before['diff_sha1']})"
    if (after["head"], after["diff_sha1"]) != (before["head"], before["diff_sha1"]):
        import hashlib

        between = _git("diff", before["head"], after["head"], "--", ".", *(f":!{m}" for m in MINE))
        same = before["diff_sha1"] == hashlib.sha1(between.encode()).hexdigest()[:12]
        if after["diff_sha1"] is None and same:
            text += f" — committed meanwhile as {after['head']}: the same code"
        else:
            text += f"; **the tree changed while the bench ran** (after: HEAD {after['head']}, diff sha1 " \
                    f"{after['diff_sha1']})"
    return text + "."


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, quick_help="a subset: every probe, one seed (< 2 min)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    add_out(ap)
    ap.add_argument("--seeds", type=int, nargs="+", help=f"simulator seeds (default {SEEDS_FULL}, quick "
                    f"{SEEDS_QUICK})")
    ap.add_argument("--keep", type=Path, help="keep every probe's tlog in this folder (to replay it by hand)")
    args = ap.parse_args(argv)
    cases = all_cases(args.quick, args.seeds)
    for c in cases:
        c["keep"] = str(args.keep.resolve()) if args.keep else None
    tree = tree_state()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="link_faults-") as tmp:
        rows = run_cases(cases, args.jobs, tmp)
    elapsed = time.perf_counter() - t0
    tree_after = tree_state()
    lines = report(rows, elapsed, args.quick, args.jobs)
    lines[2:2] = [tree_line(tree, tree_after), ""]
    stem = "link_faults_quick" if args.quick else "link_faults"
    args.out.mkdir(parents=True, exist_ok=True)
    keep = [{k: v for k, v in r.items() if k != "told"} for r in rows]
    (args.out / f"{stem}.json").write_text(json.dumps(
        {"elapsed_s": round(elapsed, 1), "jobs": args.jobs, "mission": MISSION, "duration_s": DURATION_S,
         "fault": FAULT, "tree": tree, "tree_after": tree_after, "meets": sum(r["meets"] for r in rows),
         "cases": len(rows), "runs": keep},
        indent=1, default=str) + "\n")
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print()
    print("\n".join(lines))
    print(f"\nwrote {args.out / stem}.md and .json; {len(rows)} cases in {elapsed:.0f} s")
    return 0


if __name__ == "__main__":
    start(main)
