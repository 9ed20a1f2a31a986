"""sitl_stub: the independent truth simulator mavhealth is validated against.

Own 6-DOF physics, ArduPilot thrust curve, mixer, cascaded controller, fault schedule, missions and sensor
noise. It never imports ``mavhealth``. Typical use::

    from sitl_stub import Simulator, parse_faults, make_mission
    sim = Simulator(faults=parse_faults("1:step:0.4@30", 4), mission=make_mission("hover", 60), seed=1)
    trace = sim.run(60.0, out_hz=100)

An airframe the estimator does not know (see ``sitl_stub.airframe``), with rotor vibration::

    from sitl_stub import Simulator, Vibration, hexa_x, parse_airframe
    sim = Simulator(params=hexa_x(), airframe=parse_airframe("mass=1.3,lag=0.05,cg=10,spread=0.04"),
                    vibration=Vibration(0.3), mission=make_mission("box"), seed=4)
    sim.airframe.thrust_factors, sim.airframe.cg_offset_m, sim.hover_thrust_fraction  # the truth
"""

from .airframe import AIRFRAME_KEYS, Airframe, AirframeSpec, parse_airframe
from .board import BoardId, parse_board_uid
from .controller import Controller, ControllerGains, Mixer, MixerOutput
from .faults import FaultSchedule, FaultSpec, parse_fault_spec, parse_faults
from .missions import MISSIONS, Leg, Mission, Setpoint, box, hover, make_mission, takeoff_hover_land
from .params import (
    CCW,
    CW,
    MotorSpec,
    ThrustCurve,
    VehicleParams,
    ardupilot_params,
    hexa_x,
    octo_x,
    quad_x,
    vehicle_from_geometry,
)
from .physics import Multirotor
from .sim import EstimatorModel, Sample, SensorNoise, Simulator, Trace, Vibration, WindModel

__version__ = "0.1.0"
"""The simulator's own version (with ``--board-uid`` it is AUTOPILOT_VERSION's ``flight_sw_version``)."""

__all__ = [
    "AIRFRAME_KEYS",
    "CCW",
    "CW",
    "MISSIONS",
    "Airframe",
    "AirframeSpec",
    "BoardId",
    "Controller",
    "ControllerGains",
    "EstimatorModel",
    "FaultSchedule",
    "FaultSpec",
    "Leg",
    "Mission",
    "Mixer",
    "MixerOutput",
    "MotorSpec",
    "Multirotor",
    "Sample",
    "SensorNoise",
    "Setpoint",
    "Simulator",
    "ThrustCurve",
    "Trace",
    "VehicleParams",
    "Vibration",
    "WindModel",
    "ardupilot_params",
    "box",
    "hexa_x",
    "hover",
    "make_mission",
    "parse_board_uid",
    "octo_x",
    "parse_airframe",
    "parse_fault_spec",
    "parse_faults",
    "quad_x",
    "takeoff_hover_land",
    "vehicle_from_geometry",
]
