"""A vehicle profile from what a log (or a live link) tells about the vehicle, and what it does not.

From the parameters:
- **frame and motor order**: ArduPilot FRAME_CLASS / FRAME_TYPE (QUAD, HEXA × X, +) in AP_MotorsMatrix
  numbering, or PX4's CA_ROTOR_COUNT with CA_ROTORn_PX / _PY (position, m) and _KM (yaw moment ratio;
  positive for a CCW rotor). SERVOn_FUNCTION (ArduPilot) maps outputs to motors in the pipeline.
- **thrust curve**: MOT_THST_EXPO, MOT_SPIN_MIN/MAX, MOT_PWM_MIN/MAX, MOT_BAT_VOLT_MAX/MIN (ArduPilot,
  applied by the pipeline over this profile) or THR_MDL_FAC with PWM_MAIN_MIN/MAX (PX4);
- **hover thrust**: MOT_THST_HOVER (ArduPilot, learned in flight), THR_MID (ArduCopter ≤ 3.3's hover
  throttle, in ‰) or MPC_THR_HOVER (PX4), the thrust
  fraction each motor gives at hover. It fixes K/m = g / (n · hover), which is all the translational
  dynamics need: the healthy baseline of the collective.

Not in any log, so **assumed** and reported as such: the mass (1.5 kg — only K/m matters once the hover
thrust is known), the arm (0.25 m), the inertia (scaled from the paper's airframe to that mass and arm:
J = m·arm²·(0.30, 0.31, 0.52)), the yaw moment ratio (0.016 m), the motor lag (0.03 s) and the sensor
noise. A steady hover's LOE depends only on the torque and thrust *balance*, which these do not change;
transients do depend on them, so detection times on a real vehicle are less certain than in simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import InputError
from .thrust import ThrustCurve
from .vehicle import FRAME_LAYOUTS, Motor, SensorNoise, VehicleProfile

ASSUMED_MASS_KG = 1.5
ASSUMED_ARM_M = 0.25
INERTIA_SHAPE = (0.298, 0.309, 0.516)  # UAF-02E: J / (m · arm²)
ASSUMED_YAW_MOMENT_M = 0.016
ASSUMED_MOTOR_TAU_S = 0.03
G = 9.80665
ARDUPILOT_FRAMES = {(1, 0): "quad-plus", (1, 1): "quad-x", (1, 14): "quad-cwx", (2, 0): "hexa-plus",
                    (2, 1): "hexa-x", (2, 14): "hexa-cwx", (3, 0): "octo-plus", (3, 1): "octo-x"}


@dataclass(frozen=True)
class LogVehicle:
    profile: VehicleProfile
    taken: tuple[str, ...]  # what came from the log
    assumed: tuple[str, ...]  # what did not


def profile_from_params(params: dict[str, float], name: str = "from-log",
                        hover_fraction: float | None = None, n_motors: int | None = None,
                        autopilot: int | None = None) -> LogVehicle:
    """Build the profile; ``hover_fraction`` (measured in flight) is used when no parameter gives it;
    ``n_motors`` (from the vehicle's MAV_TYPE) lets a log that names no frame fall back to an X frame
    of that many motors in ArduPilot/PX4 order, which is then listed as assumed. ``autopilot`` (the
    HEARTBEAT's MAV_AUTOPILOT) picks whose thrust curve the parameters describe (:func:`autopilot_of`)."""
    taken, assumed = [], []
    try:
        motors = _motors(params, taken)
    except InputError:
        layout = {4: "quad-x", 6: "hexa-x", 8: "octo-x"}.get(n_motors or 0)
        if layout is None:
            raise
        motors = tuple(Motor.from_arm(a, ASSUMED_ARM_M, s) for a, s in FRAME_LAYOUTS[layout])
        assumed.append(f"frame {layout} (the log names none; its MAV_TYPE has {n_motors} motors)")
    n = len(motors)
    thrust = _thrust(params, taken, autopilot_of(params, autopilot))
    hover = None
    for pname in ("MOT_THST_HOVER", "MPC_THR_HOVER"):
        v = params.get(pname)
        if v is not None and 0.05 <= v <= 0.9:
            hover = float(v)
            taken.append(f"hover thrust {hover:.3f} ({pname})")
            break
    thr_mid = params.get("THR_MID")  # ArduCopter <= 3.3: the hover throttle in 0..1000, before MOT_THST_HOVER
    if hover is None and thr_mid is not None and 50 <= thr_mid <= 900:
        hover = float(thr_mid) / 1000.0
        taken.append(f"hover throttle {hover:.3f} (THR_MID, ArduCopter 3.x: a throttle, not a thrust)")
        assumed.append("hover thrust = THR_MID's hover throttle")
    if hover is None:
        if hover_fraction is None:
            raise InputError("the log gives no hover thrust (MOT_THST_HOVER / MPC_THR_HOVER) and none was "
                             "measured; pass --vehicle")
        hover = hover_fraction
        taken.append(f"hover thrust {hover:.3f} (measured in the first steady seconds of flight)")
    mass = ASSUMED_MASS_KG
    arm = max((m.x_m ** 2 + m.y_m ** 2) ** 0.5 for m in motors)
    if not any(k.startswith("CA_ROTOR") for k in params):
        assumed.append(f"arm {ASSUMED_ARM_M} m")
    assumed += [f"mass {mass} kg (only K/m matters)", "inertia scaled from the paper's airframe",
                f"yaw moment {ASSUMED_YAW_MOMENT_M} m", f"motor lag {ASSUMED_MOTOR_TAU_S} s",
                "sensor noise: typical EKF outputs"]
    k = mass * G / (n * hover)
    inertia = tuple(mass * arm ** 2 * c for c in INERTIA_SHAPE)
    profile = VehicleProfile(name=name, mass_kg=mass, inertia_kg_m2=inertia, max_thrust_n=k,
                             yaw_moment_m=ASSUMED_YAW_MOMENT_M, motors=motors, g_m_s2=G, thrust=thrust,
                             motor_tau_s=ASSUMED_MOTOR_TAU_S, sensor_noise=SensorNoise(),
                             description="built from the log's parameters", source="log")
    return LogVehicle(profile, tuple(taken), tuple(assumed))


def _motors(params: dict[str, float], taken: list[str]) -> tuple[Motor, ...]:
    if "FRAME_CLASS" in params:
        fc, ft = int(params["FRAME_CLASS"]), int(params.get("FRAME_TYPE", 1))
        layout = ARDUPILOT_FRAMES.get((fc, ft))
        if layout is None:
            raise InputError(f"FRAME_CLASS {fc} / FRAME_TYPE {ft} is not a frame mavhealth models "
                             "(quad and hexa X, + and clockwise X; octa X and +)")
        taken.append(f"frame {layout} (FRAME_CLASS {fc}, FRAME_TYPE {ft})")
        return tuple(Motor.from_arm(a, ASSUMED_ARM_M, s) for a, s in FRAME_LAYOUTS[layout])
    n = int(params.get("CA_ROTOR_COUNT", 0))
    if n:
        motors = []
        for i in range(n):
            try:
                px, py = params[f"CA_ROTOR{i}_PX"], params[f"CA_ROTOR{i}_PY"]
            except KeyError:
                raise InputError(f"CA_ROTOR_COUNT is {n} but CA_ROTOR{i}_PX/PY are missing") from None
            km = params.get(f"CA_ROTOR{i}_KM", 0.05 if i in (0, 1) else -0.05)
            motors.append(Motor(float(px), float(py), 1 if km > 0 else -1))
        taken.append(f"{n} rotors from CA_ROTORn_PX/PY/KM")
        return tuple(motors)
    raise InputError("the log names no frame (FRAME_CLASS or CA_ROTOR_COUNT); pass --vehicle")


MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
# parameters only ArduPilot has (PX4 has MOT_ORDERING, MOT_SLEW_MAX, … but none of these)
ARDUPILOT_THRUST_PARAMS = ("MOT_THST_EXPO", "MOT_SPIN_MIN", "MOT_SPIN_MAX", "MOT_SPIN_ARM", "MOT_PWM_MIN",
                           "MOT_PWM_MAX", "MOT_THST_HOVER", "MOT_BAT_VOLT_MAX")


def autopilot_of(params: dict[str, float], autopilot: int | None = None) -> str | None:
    """"ardupilot", "px4" or None: from the HEARTBEAT's MAV_AUTOPILOT when it names one of the two,
    else from parameters only one of them has (ArduPilot's MOT_THST_EXPO / MOT_SPIN_* / MOT_PWM_*,
    PX4's THR_MDL_FAC / MPC_* / CA_*). Any ``MOT_`` name is not enough: PX4 has MOT_ORDERING too."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    if autopilot == MAV_AUTOPILOT_PX4:
        return "px4"
    if any(k in params for k in ARDUPILOT_THRUST_PARAMS):
        return "ardupilot"
    if any(k == "THR_MDL_FAC" or k.startswith(("MPC_", "CA_")) for k in params):
        return "px4"
    return None


def _thrust(params: dict[str, float], taken: list[str], autopilot: str | None) -> ThrustCurve:
    if autopilot == "ardupilot":
        taken.append("ArduPilot thrust curve (MOT_THST_EXPO, MOT_SPIN_*, MOT_PWM_*)")
        return ThrustCurve.ardupilot()  # the pipeline applies the MOT_* values over these defaults
    if autopilot == "px4" and "THR_MDL_FAC" in params:
        # PWM_MAIN_MIN1 = -1 means "PWM_MAIN_MIN" (PX4 1.x): the first positive value of each
        lo = next((params[k] for k in ("PWM_MAIN_MIN1", "PWM_MAIN_MIN", "PWM_MIN") if params.get(k, 0) > 0),
                  1000.0)
        hi = next((params[k] for k in ("PWM_MAIN_MAX1", "PWM_MAIN_MAX", "PWM_MAX") if params.get(k, 0) > lo),
                  max(2000.0, lo + 1.0))
        fac = float(params["THR_MDL_FAC"])
        taken.append(f"PX4 thrust model THR_MDL_FAC {fac:.2f}, PWM {lo:.0f}–{hi:.0f}")
        return ThrustCurve.px4(fac, float(lo), float(hi))
    taken.append("linear thrust curve (no thrust parameters found)")
    return ThrustCurve.linear()
