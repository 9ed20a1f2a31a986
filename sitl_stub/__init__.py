"""sitl_stub: the independent truth simulator mavhealth is validated against.

Own 6-DOF physics, ArduPilot thrust curve, mixer, cascaded controller, fault schedule, missions and sensor
noise. It never imports ``mavhealth``. Typical use::

    from sitl_stub import Simulator, parse_faults, make_mission
    sim = Simulator(faults=parse_faults("1:step:0.4@30", 4), mission=make_mission("hover", 60), seed=1)
    trace = sim.run(60.0, out_hz=100)
"""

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
from .sim import Sample, SensorNoise, Simulator, Trace, WindModel

__all__ = [
    "CCW",
    "CW",
    "MISSIONS",
    "Controller",
    "ControllerGains",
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
    "WindModel",
    "ardupilot_params",
    "box",
    "hexa_x",
    "hover",
    "make_mission",
    "octo_x",
    "parse_fault_spec",
    "parse_faults",
    "quad_x",
    "takeoff_hover_land",
    "vehicle_from_geometry",
]
