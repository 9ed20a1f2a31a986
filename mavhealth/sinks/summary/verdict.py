"""The verdict rules: what a flight says about each motor and about the vehicle.

- ``verdict`` per motor: ``critical`` / ``warning`` if an alert of that level was raised for it (an output
  failure such as ``Motor 1 OUTPUT AT MIN`` is critical, with ``loe`` null); else ``healthy`` if it was
  judged for at least :data:`MIN_JUDGED_S` airborne seconds; else ``not judged`` (applied by
  :class:`~mavhealth.sinks.summary.builder.SummaryBuilder`, which holds those facts).
- A motor the flight's steady balance reads as weak as a warned one (its balance LOE at the warning
  level or above) is not called healthy on an airframe without a baseline, even when neither the
  filter nor the balance could warn (the balance's σ is a healthy asymmetric airframe's): ``not
  judged``, with ``unclear`` saying why (:func:`add_balance`). Without this a motor 35 % weak from
  take-off on a vehicle identified from that flight (the identification takes the weakness in as the
  airframe's) was reported healthy, as were real flights with a propeller cut by 20–25 mm.
- ``verdict`` (top level): ``critical`` if any motor is, else ``warning`` if any motor is, else
  ``healthy`` only if every motor is healthy and reading the input did not stop early
  (``input.stopped``: the unread rest of the flight was not judged); else ``not judged``.
  ``verdict_reason`` says which motors made it so, in one line (:func:`vehicle_verdict`).
"""

from __future__ import annotations

MIN_JUDGED_S = 5.0  # judged airborne seconds a motor needs for a "healthy" verdict
VERDICTS = ("healthy", "warning", "critical", "not judged")


def _motor_list(ms: list[int]) -> str:
    return ("motor " if len(ms) == 1 else "motors ") + ", ".join(map(str, ms))


def vehicle_verdict(motors: list[dict], stopped: str | None = None) -> tuple[str, str]:
    """The vehicle's verdict and its one-line reason from the per-motor entries (see the module doc)."""
    by = {v: [m["motor"] for m in motors if m["verdict"] == v] for v in VERDICTS}
    if by["critical"]:
        return "critical", _motor_list(by["critical"]) + " critical"
    if by["warning"]:
        return "warning", _motor_list(by["warning"]) + " warning"
    if not motors:
        return "not judged", "no motor was judged: no estimate"
    if by["not judged"]:
        unclear = [m["motor"] for m in motors if m["verdict"] == "not judged" and m.get("unclear")]
        short = [n for n in by["not judged"] if n not in unclear]
        whys = []
        if short:
            whys.append(_motor_list(short) + f" judged for less than {MIN_JUDGED_S:g} s of flight")
        if unclear:
            whys.append(_motor_list(unclear) + " as weak as a warning on the flight's balance, within a "
                        "healthy airframe's spread: unclear without a --baseline")
        why = "; ".join(whys)
        return "not judged", why + (f"; reading stopped early ({stopped})" if stopped else "")
    if stopped:
        return "not judged", f"reading stopped early ({stopped}): the rest of the flight was not judged"
    return "healthy", f"every motor judged healthy for at least {MIN_JUDGED_S:g} s of flight"


def _unclear(m: dict, b: dict) -> None:
    """A motor the balance reads as weak as a warned one, not beyond a healthy airframe's spread: not
    healthy (see the module doc)."""
    m["verdict"] = "not judged"
    m["unclear"] = (f"its steady balance reads LOE {b['loe']:.2f}, as weak as a warning, within a healthy "
                    f"uncalibrated airframe's spread (σ {b['sigma']:.2f}): one flight cannot tell a loss "
                    "from the airframe; a --baseline flight of this vehicle can")


def _mark_unclear_only(summary: dict, motors: list[dict], stopped) -> None:
    """``unclear_only`` (only where a motor is ``unclear``): the flight would be healthy but for the
    balance rule — every other motor healthy, reading not stopped early. A fleet's drift baseline, there
    to learn the airframe's own pattern, takes such a flight (:mod:`mavhealth.fleet.drift`)."""
    if any(m.get("unclear") for m in motors):
        summary["unclear_only"] = (summary["verdict"] == "not judged" and not stopped
                                   and all(m["verdict"] == "healthy" or m.get("unclear") for m in motors))


def add_balance(summary: dict, balance: dict, low_rate: bool, baseline: bool = False) -> None:
    """The flight's steady balance (:func:`mavhealth.estimate.balance.judge_balance`) into ``summary``:
    ``balance`` at the top (samples, span, rate, why not), each motor's ``balance`` (eff, loe, se, sigma,
    level; null when there is none). A stream too slow for the filter (``low_rate``) is judged on it:
    ``health_basis`` "balance", each motor's verdict its balance level (``not judged`` without a
    balance), ``loe_flight`` its balance LOE ± 2σ (``loe_flight_from`` "balance"), ``judged_s`` the
    airborne seconds the balance spans, and the vehicle's verdict from those by the usual rule.
    Without a ``baseline`` (against one, the airframe's own pattern is known and the balance, relative to
    the strongest motor, is not), a motor healthy by its verdict whose balance is ``unclear`` becomes
    ``not judged`` (:func:`_unclear`) and the vehicle's verdict is taken again, with
    ``unclear_only`` (:func:`_mark_unclear_only`) — for a slow stream judged on its balance too."""
    per = balance.get("motors")
    summary["balance"] = {k: v for k, v in balance.items() if k != "motors"}
    motors = summary.get("motors", [])
    for i, m in enumerate(motors):
        m["balance"] = None if per is None or i >= len(per) else dict(per[i])
    if not low_rate:
        changed = False
        for m in motors:
            b = m["balance"]
            if not baseline and b is not None and b.get("unclear") and m["verdict"] == "healthy":
                _unclear(m, b)
                changed = True
        if changed:
            stopped = summary.get("input", {}).get("stopped")
            summary["verdict"], summary["verdict_reason"] = vehicle_verdict(motors, stopped)
            _mark_unclear_only(summary, motors, stopped)
        return
    summary["health_basis"] = "balance"
    span = balance.get("span_s") or 0.0
    for m in motors:
        b = m["balance"]
        if b is None:
            m["verdict"] = "not judged"
            m["not_judged"] = {f"balance: {balance.get('why')}": span}
            continue
        m["verdict"] = b["level"]
        if not baseline and b.get("unclear"):
            _unclear(m, b)
        m["loe_flight"] = b["loe"]
        m["loe_flight_ci"] = [round(max(b["loe"] - 2 * b["sigma"], 0.0), 4),
                              round(min(b["loe"] + 2 * b["sigma"], 1.0), 4)]
        m["loe_flight_from"] = "balance"
        m["judged_s"] = round(span, 4)
    stopped = summary.get("input", {}).get("stopped")
    summary["verdict"], summary["verdict_reason"] = vehicle_verdict(motors, stopped)
    _mark_unclear_only(summary, motors, stopped)
    if per is None:
        summary["verdict_reason"] = ("not judged: the stream is too slow for the filter and "
                                     f"{balance.get('why')}")
    elif summary["verdict"] == "healthy":
        summary["verdict_reason"] = (f"every motor's steady balance healthy over {span:.0f} s of flight (the "
                                     "stream is too slow for the filter)")
    else:
        summary["verdict_reason"] += " on the flight's steady balance (the stream is too slow for the filter)"
    summary["judged_s"] = round(span, 4) if per is not None else 0.0
    summary["airborne_s"] = max(summary.get("airborne_s") or 0.0, round(span, 4))
