"""Where a DataFlash log has the motor outputs: RCOU (outputs 1-14), and for a motor on an output above
14 the RCO2 (15-18) and RCO3 (19-32) messages ArduPilot writes right after it, which the second pass
then combines with each RCOU into one 32-channel ServoOutput.
"""

from __future__ import annotations

import logging
from pathlib import Path

from ...errors import InputError
from .reader import _columns

log = logging.getLogger("mavhealth.ingest.dataflash")  # one logger for the package, as before its split

N_SERVO = 16  # the width of a ServoOutput read from RCOU alone (SERVO_OUTPUT_RAW port 0: outputs 1-16)
N_OUTPUTS = 32  # SERVO1..SERVO32_FUNCTION; the width of a ServoOutput combined from RCOU, RCO2 and RCO3
RCOU_OUTPUTS = 14  # RCOU carries outputs 1-14 (C1..C14)
# the messages ArduPilot logs the outputs above 14 in, right after RCOU (each only while one of its
# outputs is enabled): name, first and last output (1-based)
OUTPUT_GROUPS = (("RCO2", 15, 18), ("RCO3", 19, 32))
GROUP_US = 2_000  # an RCO2/RCO3 at most this long after an RCOU is of the same output cycle


def _servo_function_output(name: str) -> int | None:
    """The 0-based output of a SERVOn_FUNCTION parameter name (n 1..32), else None."""
    if name.startswith("SERVO") and name.endswith("_FUNCTION") and name[5:-9].isdigit():
        n = int(name[5:-9])
        if 1 <= n <= N_OUTPUTS:
            return n - 1
    return None


def _group_of(out: int) -> tuple[str, int, int] | None:
    """The message (name, first, last output) that logs 0-based output ``out`` above 14."""
    return next((g for g in OUTPUT_GROUPS if g[1] <= out + 1 <= g[2]), None)


def _output_groups(reader, path: Path, present: set[str], channels: list, motor_channels: tuple[int, ...],
                   high_motor_outputs: set[int], servo_fields: tuple[str, ...]) -> tuple[dict, frozenset]:
    """Whether RCO2/RCO3 are read with RCOU: ``({type: ((field, 0-based output), ...)}, the groups a
    motor is read from)``, or ``({}, ∅)`` (RCOU alone) when no motor is on an output above 14.

    A motor whose lowest output is above 14 needs the message that logs it: without it (or without its
    field) the log is refused with an :class:`InputError` naming the parameter. An output above 14 that
    becomes a motor's only later in the log, or is a motor's second output, is read too where the log
    has its message; a later one the log lacks is warned about (that motor then reads 0)."""
    start_high = {c for c in motor_channels if c >= RCOU_OUTPUTS}
    if not start_high and not high_motor_outputs:
        missing = sorted(c for c in motor_channels if c >= len(servo_fields))
        if missing and "RCOU" in present:
            log.warning("%s: %s not in the log's RCOU (%s): read as 0", path.name,
                        ", ".join(f"output {c + 1}" for c in missing),
                        f"{servo_fields[0]}..{servo_fields[-1]}" if servo_fields else "no output fields")
        return {}, frozenset()
    function_of = {c: motor + 33 for motor, c in channels}
    why, needed, fields = [], set(), {}
    for name, first, last in OUTPUT_GROUPS:
        cols = set(_columns(reader, name)) if name in present else set()
        if "TimeUS" in cols:
            fields[name] = tuple((f"C{n}", n - 1) for n in range(first, last + 1) if f"C{n}" in cols)
    for c in sorted(start_high):
        name, first, last = _group_of(c)
        motor = f"motor {function_of[c] - 32} on output {c + 1} (SERVO{c + 1}_FUNCTION = {function_of[c]})"
        if name not in present:
            why.append(f"{motor} but the log has no {name} (outputs {first}-{last})")
        elif name not in fields:
            why.append(f"{motor} but the log's {name} has no TimeUS field")
        elif (f"C{c + 1}", c) not in fields[name]:
            why.append(f"{motor} but the log's {name} has no C{c + 1} field")
        else:
            needed.add(name)
    if why:
        raise InputError(f"{path}: {'; '.join(why)}: no PWM to read for the motor")
    for c in sorted(high_motor_outputs - start_high):
        name = _group_of(c)[0]
        if c in function_of:
            continue  # a second output of a motor read from a lower one
        if name not in fields or (f"C{c + 1}", c) not in fields[name]:
            log.warning("%s: output %d is given a motor's SERVO%d_FUNCTION during the log, but the log "
                        "has no %s with C%d: that motor's output is read as 0 from then on", path.name,
                        c + 1, c + 1, name, c + 1)
    if not {_group_of(c)[0] for c in start_high | high_motor_outputs} & fields.keys():
        return {}, frozenset()  # no motor output in the RCO2/RCO3 this log has
    rcou = tuple((f, int(f[len(f.rstrip("0123456789")):]) - 1) for f in servo_fields)  # C7 → output 6
    log.info("%s: a motor on an output above 14: RCOU and %s combined into 32-channel outputs (%s needed)",
             path.name, " and ".join(fields), " and ".join(sorted(needed)) or "none")
    return {"RCOU": rcou, **fields}, frozenset(needed)
