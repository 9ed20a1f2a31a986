"""The vehicle's frame from a DataFlash log: FRAME_CLASS → the MAV_TYPE ArduCopter reports, or where the
log has no FRAME_CLASS the number of motor outputs, the "Frame:" text message or the outputs at idle;
and the PWM the motors output armed at idle (the spin-arm PWM).
"""

from __future__ import annotations

import logging

from .outputs import N_SERVO
from .reader import _columns, _matching

log = logging.getLogger("mavhealth.ingest.dataflash")  # one logger for the package, as before its split

# FRAME_CLASS → MAV_TYPE, as ArduCopter reports it in its HEARTBEAT, for the frames the monitor models
FRAME_MAV_TYPE = {1: 2, 2: 13, 3: 14, 4: 14, 5: 13}
FRAME_CLASS_NAMES = {0: "UNDEFINED", 1: "QUAD", 2: "HEXA", 3: "OCTA", 4: "OCTAQUAD", 5: "Y6", 6: "HELI",
                     7: "TRI", 8: "SINGLE", 9: "COAX", 10: "BICOPTER", 11: "HELI_DUAL", 12: "DODECAHEXA",
                     13: "HELI_QUAD", 14: "DECA", 15: "SCRIPTING_MATRIX", 16: "6DOF_SCRIPTING",
                     17: "DYNAMIC_SCRIPTING_MATRIX"}
FRAME_MSG_CLASS = {"QUAD": 1, "HEXA": 2, "OCTA": 3, "OCTAQUAD": 4, "OCTA_QUAD": 4, "Y6": 5, "HELI": 6,
                   "TRI": 7, "SINGLE": 8, "COAX": 9, "BICOPTER": 10, "DODECA_HEXA": 12, "DECA": 14}
MOTORS_TO_CLASS = {4: 1, 6: 2, 8: 3}


def _frame_class(params: dict, channels: list, frame_msg: str | None) -> tuple[int | None, str]:
    fc = params.get("FRAME_CLASS")
    if fc is not None and fc > 0:
        return int(fc), "FRAME_CLASS"
    n = len({m for m, _ in channels})
    if n in MOTORS_TO_CLASS:
        log.info("no FRAME_CLASS in the log: %d motor outputs (SERVOn_FUNCTION 33..40) → %s", n,
                 FRAME_CLASS_NAMES[MOTORS_TO_CLASS[n]])
        return MOTORS_TO_CLASS[n], f"{n} SERVOn_FUNCTION motor outputs"
    if frame_msg in FRAME_MSG_CLASS:
        log.info("no FRAME_CLASS and no motor SERVOn_FUNCTION in the log: the text message 'Frame: %s' "
                 "gives the frame", frame_msg)
        return FRAME_MSG_CLASS[frame_msg], f"the text message 'Frame: {frame_msg}'"
    return None, "nothing in the log"


def _frame_from_idle_outputs(reader, spin_pwm: float) -> tuple[int | None, str]:
    """ArduCopter 3.x logs without FRAME_CLASS, motor SERVOn_FUNCTION or "Frame:" message (the frame was
    chosen at build time): armed at idle every motor outputs exactly the spin-armed PWM, so the number
    of leading RCOU channels at that value (±1 µs) in the first RCOU where 4, 6 or 8 are gives the frame."""
    cols = _columns(reader, "RCOU")
    fields = next((f for f in (tuple(f"{p}{i}" for i in range(1, N_SERVO + 1) if f"{p}{i}" in cols)
                               for p in ("C", "Ch", "Chan")) if f), ())
    reader.rewind()
    try:
        for k, m in enumerate(_matching(reader, ["RCOU"], [])):
            if k >= 20_000:
                break
            n = 0
            for f in fields:
                v = getattr(m, f, None)
                if not isinstance(v, int) or abs(v - spin_pwm) > 1:
                    break
                n += 1
            if n in MOTORS_TO_CLASS:
                log.info("no FRAME_CLASS, motor SERVOn_FUNCTION or frame message in the log: %d outputs at "
                         "the spin-armed PWM (%.0f µs) → %s", n, spin_pwm,
                         FRAME_CLASS_NAMES[MOTORS_TO_CLASS[n]])
                return MOTORS_TO_CLASS[n], f"{n} RCOU outputs at the spin-armed PWM"
    finally:
        reader.rewind()
    return None, "nothing in the log"


def _spin_arm_pwm(params: dict) -> float:
    """The PWM ArduCopter outputs armed at idle: MOT_PWM_MIN/MAX, or RC3_MIN/MAX when those are 0;
    plus MOT_SPIN_ARM of the range (3.4+), or the MOT_SPIN_ARMED µs of 3.x above the minimum."""
    lo, hi = params.get("MOT_PWM_MIN", 0.0), params.get("MOT_PWM_MAX", 0.0)
    if not 0 < lo < hi:
        lo, hi = params.get("RC3_MIN", 1000.0), params.get("RC3_MAX", 2000.0)
        if not 0 < lo < hi:
            lo, hi = 1000.0, 2000.0
    if "MOT_SPIN_ARM" not in params and "MOT_SPIN_ARMED" in params:
        return lo + min(max(params["MOT_SPIN_ARMED"], 0.0), hi - lo)
    spin = params.get("MOT_SPIN_ARM", 0.1)
    return lo + min(max(spin, 0.0), 1.0) * (hi - lo)
