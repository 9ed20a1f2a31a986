"""The vehicle built from a log's parameters: whose thrust curve they describe."""

from mavhealth.ingest.records import Attitude, Heartbeat, ParamValue
from mavhealth.log_vehicle import autopilot_of, profile_from_params
from mavhealth.pipeline import HealthMonitor

PX4 = {"MOT_ORDERING": 0.0, "MOT_SLEW_MAX": 0.0, "THR_MDL_FAC": 0.3, "MPC_THR_HOVER": 0.4,
       "PWM_MAIN_MIN": 1100.0, "PWM_MAIN_MAX": 1900.0}
ARDUPILOT = {"MOT_THST_EXPO": 0.65, "MOT_SPIN_MIN": 0.15, "MOT_THST_HOVER": 0.35, "FRAME_CLASS": 1.0,
             "FRAME_TYPE": 1.0}


def test_px4_motor_parameters_are_not_taken_for_ardupilots_curve():
    lv = profile_from_params(PX4, n_motors=4)
    assert lv.profile.thrust.kind == "px4"
    assert not any("ArduPilot" in t for t in lv.taken)
    assert autopilot_of(PX4) == "px4"


def test_the_heartbeats_autopilot_decides():
    assert profile_from_params(PX4, n_motors=4, autopilot=12).profile.thrust.kind == "px4"
    assert profile_from_params(ARDUPILOT, autopilot=3).profile.thrust.kind == "ardupilot"
    assert autopilot_of({"MOT_ORDERING": 0.0}) is None
    assert autopilot_of({}, 3) == "ardupilot"


def test_a_px4_vehicle_ignores_mot_parameters_in_the_monitor():
    """The monitor applies MOT_* over the profile's curve only for ArduPilot."""
    mon = HealthMonitor()
    mon.feed(Heartbeat(2, 12, False, 3))
    for name, value in {**PX4, "MOT_PWM_MIN": 1300.0, "CA_ROTOR_COUNT": 0.0}.items():
        mon.feed(ParamValue(name, value))
    mon.feed(Attitude(0, 0, 0, 0, 0, 0, 0))
    mon.vehicle.ensure_profile()
    assert mon.thrust_curve().kind == "px4"
    assert mon.thrust_curve().pwm_min_us == 1100.0


def test_px4_per_output_pwm_limits_of_minus_one_mean_the_common_ones():
    params = {**PX4, "PWM_MAIN_MIN1": -1.0, "PWM_MAIN_MAX1": -1.0, "PWM_MAIN_MIN": 1075.0,
              "PWM_MAIN_MAX": 1950.0}
    curve = profile_from_params(params, n_motors=4, autopilot=12).profile.thrust
    assert (curve.pwm_min_us, curve.pwm_max_us) == (1075.0, 1950.0)
