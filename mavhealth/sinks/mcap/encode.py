"""The messages of mavhealth's own channels as JSON bytes: ``/mavhealth/loe`` and ``/mavhealth/state`` of
an :class:`~mavhealth.events.Estimate`, ``/mavhealth/alert`` of an :class:`~mavhealth.events.Alert` or a
:class:`~mavhealth.events.Notice` (what each holds: :mod:`~mavhealth.sinks.mcap.schemas`).

One encoder for every output of these channels — the MCAP file (:class:`~mavhealth.sinks.mcap.McapSink`)
and the live Foxglove server (:mod:`mavhealth.sinks.live_foxglove`) — so that what an engineer watches
during the flight is byte for byte what the file keeps. Each output has its own :class:`EventEncoder`
(it tracks which motors were judged in flight so far). Why a step is cheap: see
:mod:`~mavhealth.sinks.mcap.writer`.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from typing import Final

from mavhealth.errors import ConfigError, UsageError
from mavhealth.events import GATE_STATES, Alert, Estimate, Notice
from mavhealth.ids import MAX_MOTORS
from mavhealth.sinks.mcap.sanitise import (
    Counts,
    McapLimits,
    encode,
    encode_strict,
    stamp,
    time_ns,
    utf8_safe,
)
from mavhealth.sinks.mcap.schemas import (
    BASES,
    DISPLAY_DECIMALS,
    FOXGLOVE_LOG_LEVELS,
    GATE_CODES,
    STATE_FIELDS,
    LoeKeys,
    loe_schema,
    state_schema,
)
from mavhealth.sinks.summary import JudgedTracker

log = logging.getLogger("mavhealth.sinks.mcap_log")  # the MCAP sink's logger: the CLI prints it


if DISPLAY_DECIMALS != 6:  # append_fixed's scale, digit tables and error bound are written for six
    raise ImportError(f"mavhealth.sinks.mcap.encode: append_fixed is written for 6 decimals, the schema "
                      f"says {DISPLAY_DECIMALS}")
_SCALE: Final = 1_000_000  # 10**DISPLAY_DECIMALS (Final: a C constant in the compiled module)
# Below this magnitude v·10⁶ < 2³³, so the double nearest it is within 2⁻²¹ (< 5e-7) of the exact value
FIXED_FAST_LIMIT: Final = 8192.0


def _c_printer() -> Callable[[tuple[bytes, ...], int, int, tuple, bytes], bytes] | None:
    """``mavhealth.sinks.mcap._fixed.message`` (_fixed.c: a message's bytes in one C call, about a tenth
    of the cost of :meth:`FixedLayout.message`'s pieces), or None where it is not built: the Python
    below gives the same bytes (tests/test_mcap_fixed.py)."""
    try:
        from mavhealth.sinks.mcap import _fixed
    except ImportError as exc:
        log.debug("mavhealth.sinks.mcap._fixed is not built (%s): numbers printed in Python", exc)
        return None
    return _fixed.message


C_PRINTER: Final = _c_printer()

_DIGITS3: Final = tuple(f"{i:03d}" for i in range(1000))  # three decimals, zero-padded
_WHOLE: Final = tuple(str(i) for i in range(1000))  # the whole part of the common values


def fixed(v: float) -> str:
    """``'%.6f' % v`` (DISPLAY_DECIMALS), the same string (see :func:`append_fixed`)."""
    parts: list[str] = []
    append_fixed(parts, v)
    return "".join(parts)


def append_fixed(parts: list[str], v: float, head: str = "", head_zero: str = "0.") -> None:
    """Appends ``head`` and the pieces of ``'%.6f' % v`` (DISPLAY_DECIMALS) to ``parts`` (``head_zero``:
    ``head + "0."``, one piece for the common values in [0, 1)): the same string once joined, without the
    C library's exact decimal conversion for the values these messages carry (that was ~40 % of a step's
    recording).

    ``v·10⁶`` in floating point is within 2⁻²¹ of the exact product where ``|v| < 8192``; rounded to the
    nearest integer it is the exact product rounded — which is what ``'%.6f'`` prints — unless it lies
    within 10⁻⁴ of a half (a tie, or a near one, where that error could cross it): those, the larger
    values and NaN/inf take ``'%.6f'`` itself. The sign is kept as ``'%.6f'`` keeps it (``-0.000000``).
    Typed for the compiled module (mavhealth/_native.py): float and int operations in C, and the digits
    from tables instead of new strings. The reference of the C printer (_fixed.c: the same rule), which
    the encoder uses where it is built."""
    if not -FIXED_FAST_LIMIT < v < FIXED_FAST_LIMIT:  # NaN too
        parts.append(head)
        parts.append("%.6f" % v)  # noqa: UP031 - the conversion this matches
        return
    x: float = v * 1e6
    n: int = round(x)
    if abs(x - n) > 0.4999:  # at or near a tie: the exact conversion decides
        parts.append(head)
        parts.append("%.6f" % v)  # noqa: UP031
        return
    negative = v < 0.0 or (v == 0.0 and math.copysign(1.0, v) < 0.0)
    m: int = -n if n < 0 else n
    whole: int = m // _SCALE
    decimals: int = m - whole * _SCALE
    high: int = decimals // 1000
    if whole == 0 and not negative:
        parts.append(head_zero)
    else:
        parts.append(head)
        if negative:
            parts.append("-")
        parts.append(_WHOLE[whole] if whole < 1000 else str(whole))
        parts.append(".")
    parts.append(_DIGITS3[high])
    parts.append(_DIGITS3[decimals - high * 1000])


MAX_PARTIAL_LAYOUTS: Final = 64  # fixed layouts of steps with motors not judged, per run (then: json)


class FixedLayout:
    """A message of fixed layout: ``{"timestamp":{"sec":S,"nsec":N},"<key>":<number>,…<tail>}``, each
    number :func:`fixed` (so the JSON number of ``round(value, 6)`` for a finite one: non-finite
    values take the json path, where they are left out).

    :meth:`encoded` is the message's bytes, printed by the C printer (:data:`C_PRINTER`) when it is
    built and ``use_c``; :meth:`message`, the Python reference, is its text."""

    __slots__ = ("_heads", "_heads_zero", "_heads_bytes", "_c")

    def __init__(self, float_keys: tuple[str, ...], use_c: bool = True):
        self._heads = tuple("," + json.dumps(key) + ":" for key in float_keys)
        self._heads_zero = tuple(head + "0." for head in self._heads)
        self._heads_bytes = tuple(head.encode() for head in self._heads)
        self._c = C_PRINTER if use_c else None

    def encoded(self, sec: int, nsec: int, values: tuple, tail: bytes = b"") -> bytes:
        """The UTF-8 bytes of :meth:`message` (``tail`` in bytes)."""
        c = self._c
        if c is not None:
            return c(self._heads_bytes, sec, nsec, values, tail)
        return self.message(sec, nsec, values, tail.decode()).encode()

    def message(self, sec: int, nsec: int, values: tuple, tail: str = "") -> str:
        """The message of ``values`` (one per key; real numbers) with ``tail`` (a JSON fragment of
        further ``"key":value`` members, or "") after them."""
        heads, heads_zero = self._heads, self._heads_zero
        if len(values) != len(heads):
            raise ValueError(f"{len(heads)} values expected, got {len(values)}")
        parts = ['{"timestamp":{"sec":', str(sec), ',"nsec":', str(nsec), "}"]
        i: int
        for i in range(len(heads)):
            append_fixed(parts, values[i], heads[i], heads_zero[i])
        if tail:
            parts.append(",")
            parts.append(tail)
        parts.append("}")
        return "".join(parts)


def check_n_motors(n_motors: object) -> None:
    if type(n_motors) is not int or not 1 <= n_motors <= MAX_MOTORS:
        raise ConfigError("n_motors", f"an integer in 1..{MAX_MOTORS}", n_motors)


class EventEncoder:
    """Encodes the events of one run for ``n_motors`` motors, within ``limits`` (strings), counting what
    it had to leave out in ``counts``; ``owner`` (the output) names it in log lines.

    :meth:`estimate`, :meth:`alert` and :meth:`notice` return the log time in ns and the message(s), or
    None for an event whose time is not a finite number (dropped, counted as ``bad_times``, said once);
    an event that is not what the pipeline makes (a wrong motor count, an unknown level) raises
    :class:`~mavhealth.errors.UsageError`."""

    def __init__(self, n_motors: int, limits: McapLimits, counts: Counts, owner: object):
        check_n_motors(n_motors)
        self.n_motors = n_motors
        self._limits = limits
        self._counts = counts
        self._owner = owner
        self.keys = keys = LoeKeys(n_motors)
        # Fixed-layout messages (FixedLayout), their display values rounded: '%.6f' of a finite float
        # is the JSON number of round(value, 6). Non-finite values take the json path (left out).
        self._loe_value_keys = (*keys.loe, *keys.std, *keys.step, "adapt", "nis")
        self._judged = JudgedTracker(n_motors)
        self._loe_layout = FixedLayout(self._loe_value_keys)
        self._state_layout = FixedLayout(STATE_FIELDS)
        self._all_judged = ",".join(f'"{k}":true' for k in keys.judged)
        self._loe_tails: dict[tuple[str, bool, str], bytes] = {}  # (gate, degraded, basis) → the tail
        # (reasons, gate, degraded, basis) → (layout, the indices of the values it keeps, tail): a step
        # with motors not judged (on the ground, every step) in a fixed layout too
        self._partial: dict[tuple, tuple[FixedLayout, tuple[int, ...], bytes]] = {}

    def loe_schema(self) -> dict:
        return loe_schema(self.keys, self._limits.max_string_chars)

    @staticmethod
    def state_schema() -> dict:
        return state_schema()

    def estimate(self, e: Estimate) -> tuple[int, bytes, bytes] | None:
        """(ns, the /mavhealth/loe message, the /mavhealth/state message) of one estimate."""
        n = self.n_motors
        step = e.loe if e.loe_step is None else e.loe_step
        if len(e.loe) != n or len(e.loe_std) != n or len(step) != n:
            raise UsageError(f"Estimate.loe/loe_std/loe_step: expected {n} values each, got "
                             f"{len(e.loe)}/{len(e.loe_std)}/{len(step)}")
        if e.basis not in BASES:
            raise UsageError(f"Estimate.basis: expected one of {BASES}, got {e.basis!r}")
        if len(e.state) != len(STATE_FIELDS):
            raise UsageError(f"Estimate.state: expected {len(STATE_FIELDS)} values, got {len(e.state)}")
        gate_code = GATE_CODES.get(e.gate)
        if gate_code is None:
            raise UsageError(f"Estimate.gate: expected one of {GATE_STATES}, got {e.gate!r}")
        # Not converted to float here (that was a sixth of the step): '%.6f' takes any real number
        # (numpy scalars, ints) as float() does, sum() refuses what is not a number, and the json path
        # converts what it keeps.
        loe_values = (*e.loe, *e.loe_std, *step, e.adapt, e.nis)
        state_values = e.state
        try:
            total = sum(loe_values)
            finite = total - total == 0.0  # all finite (an overflow to inf only costs the slow path)
            total = sum(state_values)
            state_finite = total - total == 0.0
        except (TypeError, ValueError, OverflowError) as exc:
            raise self._not_numbers(exc) from None
        # Once every motor has been judged in flight, the tracker's state no longer changes and a finite
        # estimate without reasons of its own has every motor judged: the common step skips it (the
        # sum above already said it is finite).
        reasons = None if finite and self._judged.all_flown and not e.not_judged else self._judged.reasons(e)
        ns = self.ns(e.t_s)
        if ns is None:
            return None
        sec: int = ns // 1_000_000_000  # divmod() is a generic call compiled; ns >= 0 (ns() says)
        nsec: int = ns - sec * 1_000_000_000
        degraded = bool(e.degraded)
        loe: bytes | None
        if reasons is None or (finite and not any(reasons)):
            try:
                tail = self._loe_tail(e.gate, degraded, e.basis)
                loe = self._loe_layout.encoded(sec, nsec, loe_values, tail)
            except (TypeError, ValueError, OverflowError) as exc:  # a complex number, an int too large
                raise self._not_numbers(exc) from None
        else:
            loe = self._partial_message(sec, nsec, loe_values, reasons, e.gate, gate_code, degraded, e.basis)
        if loe is None:
            loe_values = self._floats(loe_values)
            assert reasons is not None  # the fixed path above takes every step without reasons
            # a motor not judged: its loeN and loeN_std are left out (null), loeN_judged is false and
            # loeN_not_judged says why; its loeN_step (the filter's own estimate) stays
            keep = [not reasons[i % n] if i < 2 * n else True for i in range(len(loe_values))]
            values = {k: v for k, v, kept in zip(self._loe_value_keys, loe_values, keep, strict=True) if kept}
            kept_values = {k: round(v, DISPLAY_DECIMALS) for k, v in values.items() if math.isfinite(v)}
            self._counts.add("non_finite_omitted", len(values) - len(kept_values))
            loe = encode_strict({
                "timestamp": {"sec": sec, "nsec": nsec}, **kept_values,
                "gate": e.gate, "gate_code": gate_code, "degraded": degraded, "basis": e.basis,
                **{k: not r for k, r in zip(self.keys.judged, reasons, strict=True)},
                **{k: utf8_safe(r[: self._limits.max_string_chars])
                   for k, r in zip(self.keys.reason, reasons, strict=True) if r},
            }).encode()
        if state_finite:
            try:
                state = self._state_layout.encoded(sec, nsec, tuple(state_values))
            except (TypeError, ValueError, OverflowError) as exc:
                raise self._not_numbers(exc) from None
        else:
            state = encode_strict({"timestamp": {"sec": sec, "nsec": nsec},
                                   **self._finite_only(STATE_FIELDS, self._floats(state_values))}).encode()
        return ns, loe, state

    def _partial_message(self, sec: int, nsec: int, values: tuple, reasons: tuple[str, ...], gate: str,
                         gate_code: int, degraded: bool, basis: str) -> bytes | None:
        """The /mavhealth/loe message of a step with motors not judged, in a fixed layout of the members
        the json path writes, in its order (the same JSON values; the numbers as '%.6f' writes them,
        which parse to the json path's round(value, 6)); None when a value it keeps is not finite (the
        json path leaves it out and counts it) or the step's reasons are not among the few a run has."""
        key = (reasons, gate, degraded, basis)
        fixed = self._partial.get(key)
        if fixed is None:
            if len(self._partial) >= MAX_PARTIAL_LAYOUTS:
                return None
            n = self.n_motors
            kept = tuple(i for i in range(len(values)) if i >= 2 * n or not reasons[i % n])
            tail = encode_strict({
                "gate": gate, "gate_code": gate_code, "degraded": degraded, "basis": basis,
                **{k: not r for k, r in zip(self.keys.judged, reasons, strict=True)},
                **{k: utf8_safe(r[: self._limits.max_string_chars])
                   for k, r in zip(self.keys.reason, reasons, strict=True) if r},
            })[1:-1].encode()
            layout = FixedLayout(tuple(self._loe_value_keys[i] for i in kept))
            fixed = self._partial[key] = (layout, kept, tail)
        layout, kept, tail = fixed
        kept_values = tuple([values[i] for i in kept])
        try:
            total = sum(kept_values)
            if total - total != 0.0:  # one is not finite
                return None
            return layout.encoded(sec, nsec, kept_values, tail)
        except (TypeError, ValueError, OverflowError) as exc:
            raise self._not_numbers(exc) from None

    def _loe_tail(self, gate: str, degraded: bool, basis: str) -> bytes:
        """The members of /mavhealth/loe after its numbers when every motor is judged (checked values:
        a few combinations a run, each made once)."""
        key = (gate, degraded, basis)
        tail = self._loe_tails.get(key)
        if tail is None:
            tail = self._loe_tails[key] = (
                f'"gate":{json.dumps(gate)},"gate_code":{GATE_CODES[gate]},'
                f'"degraded":{"true" if degraded else "false"},"basis":{json.dumps(basis)},'
                + self._all_judged).encode()
        return tail

    def alert(self, a: Alert) -> tuple[int, bytes] | None:
        """(ns, the foxglove.Log message on /mavhealth/alert) of an alert, named ``mavhealth/motor<N>``."""
        level = FOXGLOVE_LOG_LEVELS.get(a.level)
        if level is None:
            raise UsageError(f"Alert.level: expected one of {tuple(FOXGLOVE_LOG_LEVELS)}, got {a.level!r}")
        if type(a.motor) is not int or not 1 <= a.motor <= self.n_motors:
            raise UsageError(f"Alert.motor: expected an integer in 1..{self.n_motors}, got {a.motor!r}")
        ns = self.ns(a.t_s)
        if ns is None:
            return None
        msg = {
            "timestamp": stamp(ns), "level": level, "message": str(a.text)[: self._limits.max_string_chars],
            "name": f"mavhealth/motor{a.motor}", "file": "", "line": 0,
        }
        return ns, encode(msg, self._limits)

    def notice(self, n: Notice) -> tuple[int, bytes] | None:
        """(ns, a foxglove.Log WARNING on /mavhealth/alert, named ``mavhealth/link``) of a state of the
        link."""
        ns = self.ns(n.t_s)
        if ns is None:
            return None
        msg = {"timestamp": stamp(ns), "level": FOXGLOVE_LOG_LEVELS["warning"],
               "message": str(n.text)[: self._limits.max_string_chars], "name": "mavhealth/link", "file": "",
               "line": 0}
        return ns, encode(msg, self._limits)

    def ns(self, t_s: object) -> int | None:
        """The log time of an event at ``t_s`` (s of vehicle time), or None (counted) if it has none (not a
        finite number: anything may come here)."""
        if type(t_s) is float and 0.0 <= t_s < 1.8e10:  # the common case, without a call
            return round(t_s * 1e9)
        ns = time_ns(t_s)
        if ns is None:
            if self._counts.values["bad_times"] == 0:
                log.warning("%r: dropping an event with time %r (not a finite number); counting", self._owner,
                            t_s)
            self._counts.add("bad_times")
        return ns

    # -- internals --------------------------------------------------------------------------------

    @staticmethod
    def _not_numbers(exc: Exception) -> UsageError:
        return UsageError(f"Estimate: loe, loe_std, adapt, nis, state: expected numbers ({exc})")

    def _floats(self, values) -> tuple[float, ...]:
        """``values`` as Python floats (numpy scalars too), for the json path."""
        try:
            return tuple(map(float, values))
        except (TypeError, ValueError, OverflowError) as exc:
            raise self._not_numbers(exc) from None

    def _finite_only(self, keys: tuple[str, ...], values: tuple[float, ...]) -> dict:
        """The finite ones of ``values`` by key, rounded to display decimals; the others counted."""
        out = {k: round(v, DISPLAY_DECIMALS) for k, v in zip(keys, values, strict=True) if math.isfinite(v)}
        self._counts.add("non_finite_omitted", len(values) - len(out))
        return out
