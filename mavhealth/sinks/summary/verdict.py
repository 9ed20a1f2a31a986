"""The verdict rules: what a flight says about each motor and about the vehicle.

- ``verdict`` per motor: ``critical`` / ``warning`` if an alert of that level was raised for it (an output
  failure such as ``Motor 1 OUTPUT AT MIN`` is critical, with ``loe`` null); else ``healthy`` if it was
  judged for at least :data:`MIN_JUDGED_S` airborne seconds; else ``not judged`` (applied by
  :class:`~mavhealth.sinks.summary.builder.SummaryBuilder`, which holds those facts).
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
        why = _motor_list(by["not judged"]) + f" judged for less than {MIN_JUDGED_S:g} s of flight"
        return "not judged", why + (f"; reading stopped early ({stopped})" if stopped else "")
    if stopped:
        return "not judged", f"reading stopped early ({stopped}): the rest of the flight was not judged"
    return "healthy", f"every motor judged healthy for at least {MIN_JUDGED_S:g} s of flight"
