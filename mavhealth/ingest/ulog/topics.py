"""Which ULog topic each record is made of, and how: the streams of Attitude (``vehicle_attitude`` with
the latest body rates), LocalPosition, ServoOutput (``actuator_outputs`` or ``actuator_motors``, in µs,
in PX4's motor order), LandedState, Battery and ParamValue, each a time column and a maker of
``(record, raw)`` per row. A builder is handed the :class:`~.source.UlogSource` (``usource``) whose
counts it adds to (``_bad``, ``skipped``) and whose topics used it records (``_used``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ..records import Attitude, Battery, LandedState, LocalPosition, ParamValue, Raw, Record, ServoOutput

log = logging.getLogger("mavhealth.ingest.ulog")  # one logger for the package, as before its split

MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR = 1, 2
RATE_MAX_AGE_US = 500_000
PWM_DEFAULT_MIN_US, PWM_DEFAULT_MAX_US = 1000, 2000
N_SERVO = 16

# merge order of records with the same timestamp
_P_HB0, _P_PARAM0, _P_HB, _P_PARAM, _P_LANDED, _P_BATT, _P_POS, _P_SERVO, _P_ATT = range(9)


class _Stream(NamedTuple):
    t_us: np.ndarray  # int64, one per item
    prio: int
    make: Callable[[int], tuple[Record, Raw]]


def _attitude(usource, topics: dict) -> tuple[_Stream | None, str]:
    d = topics.get("vehicle_attitude")
    if d is None:
        log.warning("%s: no vehicle_attitude: no Attitude records", usource.path.name)
        return None, ""
    usource._used.add("vehicle_attitude")
    t = d["timestamp"].astype(np.int64)
    q = np.column_stack([d[f"q[{i}]"] for i in range(4)]).astype(float)
    if "rollspeed" in d:
        source = "vehicle_attitude.rollspeed/pitchspeed/yawspeed"
        rates = np.column_stack([d["rollspeed"], d["pitchspeed"], d["yawspeed"]]).astype(float)
        rate_t = t
        rate_fields = ("rollspeed", "pitchspeed", "yawspeed")
    else:
        if "vehicle_angular_velocity" in topics:
            r, prefix = topics["vehicle_angular_velocity"], "xyz"
            source = "vehicle_angular_velocity.xyz"
        elif "sensor_combined" in topics:
            r, prefix = topics["sensor_combined"], "gyro_rad"
            source = "sensor_combined.gyro_rad"
        else:
            log.warning("%s: no body rates (vehicle_angular_velocity, sensor_combined): no Attitude "
                        "records", usource.path.name)
            return None, ""
        usource._used.add(source.split(".")[0])
        rt = r["timestamp"].astype(np.int64)
        k = np.searchsorted(rt, t, side="right") - 1
        ok = k >= 0
        kk = np.clip(k, 0, None)
        ok &= (t - rt[kk]) <= RATE_MAX_AGE_US
        n_wait = int(np.count_nonzero(~ok))
        if n_wait:
            usource.skipped["vehicle_attitude without a recent rate sample"] += n_wait
        rates = np.column_stack([r[f"{prefix}[{i}]"][kk] for i in range(3)]).astype(float)
        rate_t = rt[kk]
        rate_fields = tuple(f"{source.split('.')[0]}.{prefix}[{i}]" for i in range(3))
        t, q, rates, rate_t = t[ok], q[ok], rates[ok], rate_t[ok]
    norm = np.linalg.norm(q, axis=1)
    finite = np.isfinite(q).all(axis=1) & np.isfinite(rates).all(axis=1) & (norm > 0.5)
    usource._bad("vehicle_attitude not finite", int(np.count_nonzero(~finite)))
    t, q, rates, rate_t, norm = t[finite], q[finite], rates[finite], rate_t[finite], norm[finite]
    euler = quat_to_euler_zyx(q / norm[:, None])
    values = np.column_stack([euler, rates, q])
    t_list = t.tolist()
    rate_t_list = rate_t.tolist()
    q_names = tuple(f"q[{i}]" for i in range(4))

    def make(i: int) -> tuple[Record, Raw]:
        v = values[i].tolist()
        ts = t_list[i]
        raw = {"timestamp": ts, **dict(zip(q_names, v[6:10], strict=True)),
               "rate_timestamp": rate_t_list[i], **dict(zip(rate_fields, v[3:6], strict=True))}
        return Attitude(ts // 1000, *v[:6]), Raw("vehicle_attitude", raw)

    return _Stream(t, _P_ATT, make), source

def _local_position(usource, d) -> _Stream | None:
    if d is None:
        log.warning("%s: no vehicle_local_position: no LocalPosition records", usource.path.name)
        return None
    usource._used.add("vehicle_local_position")
    t = d["timestamp"].astype(np.int64)
    names = ("x", "y", "z", "vx", "vy", "vz")
    values = np.column_stack([d[n] for n in names]).astype(float)
    valid = np.ones(len(t), dtype=bool)
    for flag in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid"):
        if flag in d:
            valid &= d[flag].astype(bool)
    usource._bad("vehicle_local_position not valid (xy/z/v_xy/v_z_valid false)",
              int(np.count_nonzero(~valid)))
    finite = np.isfinite(values).all(axis=1)
    usource._bad("vehicle_local_position not finite", int(np.count_nonzero(valid & ~finite)))
    keep = valid & finite
    t, values = t[keep], values[keep]
    t_list = t.tolist()

    def make(i: int) -> tuple[Record, Raw]:
        v = values[i].tolist()
        ts = t_list[i]
        raw = {"timestamp": ts, **dict(zip(names, v, strict=True))}
        return LocalPosition(ts // 1000, *v), Raw("vehicle_local_position", raw)

    return _Stream(t, _P_POS, make)

def _servo(usource, topics: dict, params: dict[str, float]) -> tuple[_Stream | None, str, str]:
    motor_chan = _motor_channels(params)  # motor m (1-based) → 0-based main channel
    out = topics.get("actuator_outputs")
    no_main_motor = motor_chan is not None and not motor_chan  # PWM_MAIN_FUNC* assign no motor
    use_motors = "actuator_motors" in topics and (out is None or no_main_motor)
    if not use_motors and out is not None:
        t = out["timestamp"].astype(np.int64)
        n_ch = _array_len(out, "output", N_SERVO)
        vals = np.column_stack([out[f"output[{i}]"] for i in range(n_ch)]).astype(float)
        unused = np.zeros(vals.shape, dtype=bool)
        if "noutputs" in out:
            unused = np.arange(n_ch)[None, :] >= out["noutputs"].astype(np.int64)[:, None]
            vals[unused] = 0.0
        fin = vals[np.isfinite(vals)]
        normalised = fin.size > 0 and fin.max() > 0 and fin.max() <= 1.0 + 1e-6 and fin.min() >= -1 - 1e-6
        if normalised:
            lo, hi = _pwm_limits(params, list(range(n_ch)))
            pwm = np.where(np.isfinite(vals) & ~unused, lo + np.clip(vals, 0.0, 1.0) * (hi - lo), 0.0)
            log.info("%s: actuator_outputs are normalised; converted to µs with PWM_MAIN_MIN/MAX",
                     usource.path.name)
        else:
            pwm = np.where(np.isfinite(vals), vals, 0.0)
            bad_range = int(np.count_nonzero((pwm < 0) | (pwm > 3000)))
            if bad_range:
                log.warning("%s: %d actuator_outputs values outside 0..3000: not PWM µs (DShot, UAVCAN?)",
                            usource.path.name, bad_range)
        order = _channel_order(motor_chan, n_ch)
        pwm = pwm[:, order]
        field_names = tuple(f"output[{i}]" for i in range(n_ch))
        raw_vals = vals
        source, scale = "actuator_outputs", "normalised" if normalised else "pwm"
    else:
        mot = topics.get("actuator_motors")
        if mot is None:
            log.warning("%s: neither actuator_outputs nor actuator_motors: no ServoOutput records",
                        usource.path.name)
            return None, "", ""
        t = mot["timestamp"].astype(np.int64)
        n_m = _array_len(mot, "control", N_SERVO)
        raw_vals = np.column_stack([mot[f"control[{i}]"] for i in range(n_m)]).astype(float)
        chans = [(motor_chan or {}).get(m + 1, m) for m in range(n_m)]
        lo, hi = _pwm_limits(params, chans)
        pwm = np.where(np.isfinite(raw_vals), lo + np.clip(raw_vals, 0.0, 1.0) * (hi - lo), 0.0)
        field_names = tuple(f"control[{i}]" for i in range(n_m))
        source, scale = "actuator_motors", "normalised"
    usource._used.add(source)
    pwm_i = np.zeros((len(t), N_SERVO), dtype=np.int64)
    pwm_i[:, :pwm.shape[1]] = np.rint(np.clip(pwm, 0, 65535)).astype(np.int64)[:, :N_SERVO]
    t_list = t.tolist()

    def make(i: int) -> tuple[Record, Raw]:
        ts = t_list[i]
        raw = {"timestamp": ts, **dict(zip(field_names, _json_floats(raw_vals[i]), strict=True))}
        return ServoOutput(ts, tuple(pwm_i[i].tolist())), Raw(source, raw)

    return _Stream(t, _P_SERVO, make), source, scale

def _landed(usource, d) -> _Stream | None:
    if d is None:
        return None
    t = d["timestamp"].astype(np.int64)
    flags = [n for n in ("landed", "maybe_landed", "ground_contact") if n in d]
    if not flags:
        return None
    usource._used.add("vehicle_land_detected")
    cols = np.column_stack([d[n] for n in flags]).astype(np.int64)
    on_ground = cols.any(axis=1)
    state = np.where(on_ground, MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR).tolist()
    t_list = t.tolist()

    def make(i: int) -> tuple[Record, Raw]:
        raw = {"timestamp": t_list[i], **dict(zip(flags, cols[i].tolist(), strict=True))}
        return LandedState(state[i]), Raw("vehicle_land_detected", raw)

    return _Stream(t, _P_LANDED, make)

def _battery(usource, d) -> _Stream | None:
    if d is None:
        return None
    if "voltage_filtered_v" not in d and "voltage_v" not in d:
        return None
    usource._used.add("battery_status")
    t = d["timestamp"].astype(np.int64)
    v = d["voltage_filtered_v"] if "voltage_filtered_v" in d else d["voltage_v"]
    v = v.astype(float)
    if "voltage_filtered_v" in d and "voltage_v" in d:
        v = np.where(np.isfinite(v) & (v > 0), v, d["voltage_v"].astype(float))
    ok = np.isfinite(v) & (v > 0)
    if "connected" in d:
        ok &= d["connected"].astype(bool)
    volts = [x if good else None for x, good in zip(v.tolist(), ok.tolist(), strict=True)]
    t_list = t.tolist()

    def make(i: int) -> tuple[Record, Raw]:
        raw = {"timestamp": t_list[i], "voltage_v": volts[i]}
        return Battery(volts[i]), Raw("battery_status", raw)

    return _Stream(t, _P_BATT, make)


def _params(initial: list[tuple[str, float]], changed: list[tuple[int, str, float]],
            t_first: int) -> list[_Stream]:
    def make0(i: int) -> tuple[Record, Raw]:
        k, v = initial[i]
        return ParamValue(k, v), Raw("parameter", {"timestamp": t_first, "name": k, "value": v})

    def make1(i: int) -> tuple[Record, Raw]:
        t, k, v = changed[i]
        return ParamValue(k, v), Raw("parameter", {"timestamp": t, "name": k, "value": v})

    return [_Stream(np.full(len(initial), t_first, dtype=np.int64), _P_PARAM0, make0),
            _Stream(np.array([c[0] for c in changed], dtype=np.int64), _P_PARAM, make1)]


def quat_to_euler_zyx(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) = (w, x, y, z), body to NED → (n, 3) roll, pitch, yaw (rad), ZYX order
    (as PX4's ``matrix::Eulerf`` of its DCM away from gimbal lock)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


def _motor_channels(params: dict[str, float]) -> dict[int, int] | None:
    """Motor (1-based) → 0-based main output channel from ``PWM_MAIN_FUNC<n>`` (101 = motor 1); None
    when the log has no such parameters (PX4 before control allocation: motors on channels 1..n)."""
    funcs = {int(k[13:]): int(v) for k, v in params.items()
             if k.startswith("PWM_MAIN_FUNC") and k[13:].isdigit()}
    if not funcs:
        return None
    return {f - 100: ch - 1 for ch, f in sorted(funcs.items()) if 101 <= f <= 112}


def _channel_order(motor_chan: dict[int, int] | None, n_ch: int) -> list[int]:
    """Column order that puts motor 1..n first (in PX4's motor order), then the other channels."""
    if not motor_chan:
        return list(range(n_ch))
    motors = [motor_chan[m] for m in sorted(motor_chan) if motor_chan[m] < n_ch]
    return motors + [c for c in range(n_ch) if c not in motors]


def _pwm_limits(params: dict[str, float], channels: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Per 0-based main channel: PWM_MAIN_MIN<n>/MAX<n>, else PWM_MAIN_MIN/MAX, else 1000/2000 µs
    (PX4 uses -1 for "not set")."""
    def one(prefix: str, ch: int, default: int) -> float:
        for name in (f"PWM_MAIN_{prefix}{ch + 1}", f"PWM_MAIN_{prefix}"):
            v = params.get(name)
            if v is not None and v > 0:
                return float(v)
        return float(default)

    lo = np.array([one("MIN", c, PWM_DEFAULT_MIN_US) for c in channels])
    hi = np.array([one("MAX", c, PWM_DEFAULT_MAX_US) for c in channels])
    return lo, hi


def _array_len(d: dict, name: str, limit: int) -> int:
    """How many of ``name[0]``, ``name[1]``, ... (at most ``limit``) the topic has, in a row."""
    n = 0
    while n < limit and f"{name}[{n}]" in d:
        n += 1
    return n


def _json_floats(values: np.ndarray) -> list[float | None]:
    return [v if math.isfinite(v) else None for v in values.tolist()]
