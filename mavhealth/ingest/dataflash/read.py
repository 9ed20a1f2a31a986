"""The second pass over a DataFlash log: its messages, their times checked against their neighbours
(:func:`_timed`), turned into records (:func:`_read`: ATT with its rate sample, RCOU combined with
RCO2/RCO3, XKF1, PARM, BAT, arming events) and sorted by time through a short reorder buffer
(:func:`_ordered`).
"""

from __future__ import annotations

import heapq
import logging
import math
import struct
from collections import Counter
from dataclasses import dataclass

from ...events import InputStats
from ..records import Attitude, Battery, LocalPosition, ParamValue, Raw, ServoOutput
from .facts import LogFacts, _arming_of
from .outputs import GROUP_US, N_OUTPUTS, N_SERVO

log = logging.getLogger("mavhealth.ingest.dataflash")  # one logger for the package, as before its split

REORDER_US = 100_000
PAIR_US = 20_000  # the rate sample logged with an ATT is at most this far from it
JUMP_US = 1_000_000  # a time this far ahead of the messages before it must be confirmed by those after
CONFIRM = 3  # … by this many timed messages near it, else it is a corrupt time and the message is dropped
MAX_PWM_US = 3000
MAX_RATE_RAD_S = 40.0  # gyros of these autopilots saturate at 2000 °/s ≈ 35 rad/s
PRIO_STATE, PRIO_SERVO, PRIO_POSITION, PRIO_ATTITUDE = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class _Arming:
    """An arming event of the log (internal: becomes a Heartbeat if it changes the state)."""

    armed: bool
    source: str


def _finite(*values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _wrap_pi(a: float) -> float:
    """An angle in (−π, π]."""
    return math.pi - (math.pi - a) % (2 * math.pi)


def _timed(msgs, facts: LogFacts, stats: InputStats):
    """``(t_us, message)`` in file order, the message's time checked against its neighbours.

    DataFlash is written in time order, so a time more than :data:`JUMP_US` ahead of the messages
    before it is either a real gap (logging paused) or a corrupt time field: it is held until
    :data:`CONFIRM` timed messages after it agree (real: all are passed on) or one falls back near the
    old time (corrupt: the held messages with a time are dropped and counted bad); at the end of the
    log they are passed on. Messages more than
    ``REORDER_US`` behind are dropped and counted bad too (the reorder stage would drop them anyway).
    A message of a type without a time field (PARM, EV of 3.x logs) gets the time of the last one."""
    time_fields = facts.time_fields
    ref: int | None = None  # the latest accepted time
    held: list[tuple[int | None, object]] = []  # after a jump ahead, waiting for confirmation
    n_held = 0  # timed messages in ``held``
    dropped = 0

    def time_of(m) -> int | None | bool:
        tf = time_fields.get(m.get_type())
        if tf is None:
            return None
        v = getattr(m, tf[0], None)
        return v * tf[1] if isinstance(v, int) and v >= 0 else False

    for m in msgs:
        try:
            t = time_of(m)
        except Exception:  # noqa: BLE001 - a field pymavlink cannot decode
            t = False
        if t is False:
            stats.bad += 1
            continue
        if held:
            if t is None:
                held.append((None, m))
                continue
            if abs(t - held[0][0]) <= JUMP_US:
                held.append((t, m))
                n_held += 1
                if n_held >= CONFIRM:  # a real gap
                    for th, mh in held:
                        ref = th if th is not None and th > ref else ref
                        yield (ref if th is None else th), mh
                    held, n_held = [], 0
                continue
            dropped += n_held  # the times after the jump were corrupt
            stats.bad += n_held
            for th, mh in held:
                if th is None:
                    yield ref, mh
            held, n_held = [], 0
        if t is None:
            yield (ref or 0), m
            continue
        if ref is None:
            ref = t
        elif t > ref + JUMP_US:
            held, n_held = [(t, m)], 1
            continue
        elif t < ref - REORDER_US:
            dropped += 1
            stats.bad += 1
            continue
        ref = max(ref, t)
        yield t, m
    for th, mh in held:  # after a jump at the very end of the log: nothing to tell, passed on
        ref = th if th is not None and th > ref else ref
        yield (ref if th is None else th), mh
    if dropped:
        log.warning("dropped %d messages whose time jumps implausibly (corrupt time fields)", dropped)


def _read(msgs, facts: LogFacts, stats: InputStats):
    """Items ``(t_us, prio, record, raw)`` in file order from ``(t_us, message)``; an ATT waits for its
    rate sample (≤ PAIR_US). A message with a NaN/infinite or implausible value, or a field pymavlink
    cannot decode, is skipped and counted bad.

    With ``facts.output_fields`` (a motor on an output above 14) an RCOU waits for the RCO2/RCO3 of its
    output cycle (written right after it, ≤ GROUP_US): one 32-channel ServoOutput at the RCOU's time,
    yielded once every group read has come, or when the cycle ends (the next RCOU, a message later than
    GROUP_US) with the groups the motors need; without them it is dropped and counted bad."""
    rate_type, pos_type, bat_type = facts.rate_type, facts.position_type, facts.battery_type
    servo_fields = facts.servo_fields
    motors = [c for c in facts.motor_channels if c < len(servo_fields)]
    pad = (0,) * (N_SERVO - len(servo_fields))
    wide = facts.output_fields  # {} unless a motor is on an output above 14
    groups = frozenset(wide) - {"RCOU"}
    needed = facts.needed_groups
    frame = None  # a wide RCOU waiting for its groups: (t_us, pwm list, groups seen, raw fields)
    incomplete: Counter = Counter()  # wide RCOU dropped: the needed group(s) that did not come
    orphans = 0  # RCO2/RCO3 without an RCOU just before them
    angle, volt_scale = facts.angle_scale, facts.volt_scale
    rate: tuple[int, tuple[float, float, float]] | None = None  # the latest (t_us, p, q, r)
    pending = None  # an ATT (t_us, roll, pitch, yaw, msg) waiting for the rate sample logged with it
    bad_names: Counter = Counter()

    def bad(what: str) -> None:
        stats.bad += 1
        bad_names[what] += 1
        if stats.bad <= 5:
            log.warning("skipped %s with a NaN, infinite or implausible field", what)

    def attitude(att, pqr):
        t_us, roll, pitch, yaw, msg = att
        return (t_us, PRIO_ATTITUDE, Attitude(t_us // 1000, roll, pitch, yaw, *pqr), msg)

    def combined(f):
        """The item of a wide RCOU with its groups, or None (counted bad)."""
        t0, pwm, seen, fields = f
        if not needed <= seen:
            stats.bad += 1
            incomplete["+".join(sorted(needed - seen))] += 1
            return None
        if not all(0 <= pwm[c] <= MAX_PWM_US for c in facts.motor_channels):
            bad("RCOU")
            return None
        fields["synthesised_from"] = "+".join(["RCOU", *sorted(seen)])
        return (t0, PRIO_SERVO, ServoOutput(t0, tuple(v if 0 <= v <= MAX_PWM_US else 0 for v in pwm)),
                Raw("RCOU", fields))

    for t_us, m in msgs:
        t = m.get_type()
        if frame is not None and (t == "RCOU" or t_us - frame[0] > GROUP_US or t in frame[2]):
            item, frame = combined(frame), None
            if item is not None:
                yield item
        if pending is not None and (t_us - pending[0] > PAIR_US or t == "ATT"):
            if rate is not None:
                yield attitude(pending, rate[1])
            pending = None
        try:
            if t == "ATT":
                roll, pitch, yaw = m.Roll, m.Pitch, m.Yaw
                if not _finite(roll, pitch, yaw) or abs(roll * angle) > 180.5 or abs(pitch * angle) > 90.5 \
                        or abs(yaw * angle) > 360.5:
                    bad("ATT")
                    continue
                pending = (t_us, math.radians(roll * angle), math.radians(pitch * angle),
                           _wrap_pi(math.radians(yaw * angle)), m)
            elif t == rate_type:
                if t == "RATE":
                    pqr = (m.R, m.P, m.Y)
                    if not _finite(*pqr):
                        bad(t)
                        continue
                    pqr = tuple(math.radians(v) for v in pqr)
                else:
                    if getattr(m, "I", 0) != 0:
                        continue
                    pqr = (m.GyrX, m.GyrY, m.GyrZ)
                    if not _finite(*pqr):
                        bad(t)
                        continue
                if max(map(abs, pqr)) > MAX_RATE_RAD_S:
                    bad(t)
                    continue
                if pending is not None:
                    before = abs(pending[0] - rate[0]) if rate is not None else math.inf
                    yield attitude(pending, pqr if abs(t_us - pending[0]) <= before else rate[1])
                    pending = None
                rate = (t_us, pqr)
            elif t == "RCOU" and wide:
                pwm = [0] * N_OUTPUTS
                for f, i in wide["RCOU"]:
                    pwm[i] = int(getattr(m, f))
                fields = m.to_dict()
                fields.pop("mavpackettype", None)
                frame = (t_us, pwm, set(), fields)
            elif t in groups:
                if frame is None or t_us < frame[0]:
                    orphans += 1
                    continue
                values = [(f, i, int(getattr(m, f))) for f, i in wide[t]]
                for f, i, v in values:
                    frame[1][i] = v
                    frame[3][f] = v
                frame[2].add(t)
                if frame[2] == groups:
                    item, frame = combined(frame), None
                    if item is not None:
                        yield item
            elif t == "RCOU":
                pwm = [int(getattr(m, c)) for c in servo_fields]
                if not all(0 <= pwm[c] <= MAX_PWM_US for c in motors):
                    bad(t)
                    continue
                pwm = tuple(v if 0 <= v <= MAX_PWM_US else 0 for v in pwm) + pad
                yield (t_us, PRIO_SERVO, ServoOutput(t_us, pwm), m)
            elif t == pos_type:
                if getattr(m, "C", 0) != 0:
                    continue
                ned = (m.PN, m.PE, m.PD, m.VN, m.VE, m.VD)
                if not _finite(*ned):
                    bad(t)
                    continue
                yield (t_us, PRIO_POSITION, LocalPosition(t_us // 1000, *map(float, ned)), m)
            elif t == "PARM":
                name, value = m.Name, m.Value
                if not _finite(value) or not isinstance(name, str):
                    bad(f"PARM {name}")
                    continue
                yield (t_us, PRIO_STATE, ParamValue(name, float(value)), m)
            elif t == bat_type:
                if getattr(m, "Instance", getattr(m, "I", 0)) != 0:
                    continue
                volt = m.Volt
                if not _finite(volt):
                    bad(t)
                    continue
                volt = float(volt) * volt_scale
                yield (t_us, PRIO_STATE, Battery(volt if volt > 0 else None), m)
            elif t in ("ARM", "EV"):
                armed = _arming_of(m)
                if armed is not None:
                    yield (t_us, PRIO_STATE, _Arming(armed, t), m)
        except (AttributeError, TypeError, ValueError, OverflowError, UnicodeError, struct.error):
            bad(t)  # a field a corrupt format or body left undecodable
    if frame is not None:
        item = combined(frame)
        if item is not None:
            yield item
    if pending is not None and rate is not None:
        yield attitude(pending, rate[1])
    if bad_names:
        log.warning("skipped for NaN/infinite/implausible fields: %s", dict(bad_names))
    if incomplete:
        log.warning("dropped %d RCOU not followed within %.0f ms by the message of a motor's output (%s)",
                    sum(incomplete.values()), GROUP_US / 1000,
                    ", ".join(f"{n} without {g}" for g, n in sorted(incomplete.items())))
    if orphans:
        log.debug("ignored %d RCO2/RCO3 without an RCOU just before them", orphans)


def _ordered(items, stats: InputStats):
    """Items sorted by (t_us, prio, arrival) through a buffer of REORDER_US; later stragglers are dropped."""
    heap: list = []
    seq = 0
    released = -1
    late = 0
    for t_us, prio, rec, raw in items:
        if t_us < released:
            late += 1
            stats.bad += 1
            continue
        heapq.heappush(heap, (t_us, prio, seq, rec, raw))
        seq += 1
        while heap and heap[0][0] < t_us - REORDER_US:
            item = heapq.heappop(heap)
            released = item[0]
            yield item
    while heap:
        yield heapq.heappop(heap)
    if late:
        log.warning("dropped %d records more than %.1f s out of time order", late, REORDER_US / 1e6)
