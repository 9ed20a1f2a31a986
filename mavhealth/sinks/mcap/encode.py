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

import logging
import math

from mavhealth.errors import ConfigError, UsageError
from mavhealth.events import GATE_STATES, Alert, Estimate, Notice
from mavhealth.ids import MAX_MOTORS
from mavhealth.sinks.mcap.sanitise import (
    Counts,
    McapLimits,
    encode,
    encode_strict,
    printf_template,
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
        # Fixed-layout messages are printf'd, their display values rounded: '%.6f' of a finite float is
        # the JSON number of round(value, 6). Non-finite values take the json path (left out).
        self._loe_value_keys = (*keys.loe, *keys.std, *keys.step, "adapt", "nis")
        self._judged = JudgedTracker(n_motors)
        display = f"%.{DISPLAY_DECIMALS}f"
        self._loe_template = printf_template(self._loe_value_keys,
                                             '"gate":"%s","gate_code":%d,"degraded":%s,"basis":"%s",'
                                             + ",".join(f'"{k}":true' for k in keys.judged), display)
        self._state_template = printf_template(STATE_FIELDS, float_format=display)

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
        sec, nsec = divmod(ns, 1_000_000_000)
        degraded = "true" if e.degraded else "false"
        if reasons is None or (finite and not any(reasons)):
            try:
                loe = self._loe_template % (sec, nsec, *loe_values, e.gate, gate_code, degraded, e.basis)
            except (TypeError, ValueError, OverflowError) as exc:  # a complex number, an int too large
                raise self._not_numbers(exc) from None
        else:
            loe_values = self._floats(loe_values)
            # a motor not judged: its loeN and loeN_std are left out (null), loeN_judged is false and
            # loeN_not_judged says why; its loeN_step (the filter's own estimate) stays
            keep = [not reasons[i % n] if i < 2 * n else True for i in range(len(loe_values))]
            values = {k: v for k, v, kept in zip(self._loe_value_keys, loe_values, keep, strict=True) if kept}
            kept_values = {k: round(v, DISPLAY_DECIMALS) for k, v in values.items() if math.isfinite(v)}
            self._counts.add("non_finite_omitted", len(values) - len(kept_values))
            loe = encode_strict({
                "timestamp": {"sec": sec, "nsec": nsec}, **kept_values,
                "gate": e.gate, "gate_code": gate_code, "degraded": bool(e.degraded), "basis": e.basis,
                **{k: not r for k, r in zip(self.keys.judged, reasons, strict=True)},
                **{k: utf8_safe(r[: self._limits.max_string_chars])
                   for k, r in zip(self.keys.reason, reasons, strict=True) if r},
            })
        if state_finite:
            try:
                state = self._state_template % (sec, nsec, *state_values)
            except (TypeError, ValueError, OverflowError) as exc:
                raise self._not_numbers(exc) from None
        else:
            state = encode_strict({"timestamp": {"sec": sec, "nsec": nsec},
                                   **self._finite_only(STATE_FIELDS, self._floats(state_values))})
        return ns, loe.encode(), state.encode()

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
