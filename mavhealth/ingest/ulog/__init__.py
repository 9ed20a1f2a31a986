"""PX4 ULog (``.ulg``) logs → the project's records (:mod:`mavhealth.ingest.records`), in time order.

The log is parsed with pyulog (PX4's own reference parser; :mod:`.source` is the only module that
imports it), which loads the whole file into memory, so files larger than
:data:`MAX_ULOG_BYTES` are refused. Only the topics in :data:`TOPICS` are parsed (and ``sensor_combined``
in logs without ``vehicle_angular_velocity``), not everything the log has.

Times are PX4's ``timestamp`` fields: µs since the autopilot booted (``t_boot_ms = timestamp // 1000``,
``ServoOutput.t_boot_us = timestamp``). PX4 SITL of some versions stamps with the host's clock instead,
so a SITL log may start at ~1.7e15 µs; the records keep the log's clock either way, and so do
:attr:`UlogSource.fault_events`. Every record has sysid 1, compid 1.

What each record is made of (instance 0 of every topic):

* ``Heartbeat`` from ``vehicle_status``: ``mav_type`` is its ``system_type`` (a MAV_TYPE), else the
  ``MAV_TYPE`` parameter, else inferred from ``vehicle_type`` (1 = rotary wing) and the rotor count
  (``CA_ROTOR_COUNT``, else the motors ``PWM_MAIN_FUNCn`` assigns, else the enabled ``actuator_motors``
  channels); autopilot 12 (MAV_AUTOPILOT_PX4); armed = ``arming_state == 2`` (ARMING_STATE_ARMED in old
  and new PX4 alike); system_status 4 (ACTIVE) armed, 3 (STANDBY) not. Without ``vehicle_status``,
  ``actuator_armed.armed`` gives the arming state. One is yielded first of all (the state of the first
  sample: PX4's logger writes each topic's current value when it starts, so that sample describes the
  log's start), one at every change of the arming state, and one per second of log time.
* ``ParamValue``: every initial parameter right after that first heartbeat, and each changed parameter
  at the time pyulog gives it (the last data timestamp before it).
* ``Attitude``: one per ``vehicle_attitude`` sample, its quaternion ``q`` = (w, x, y, z), FRD body to
  NED, turned into ZYX Euler angles (roll, pitch, yaw), with the latest measured body rates at or
  before it: ``vehicle_angular_velocity.xyz`` (filtered, bias-corrected gyro), or in logs without that
  topic ``sensor_combined.gyro_rad`` (raw gyro), or in very old logs ``vehicle_attitude``'s own
  ``rollspeed/pitchspeed/yawspeed``. ``vehicle_rates_setpoint`` is a setpoint and never used. Samples
  before the first rate sample, or whose latest rate sample is older than 0.5 s, are skipped.
* ``LocalPosition`` from ``vehicle_local_position`` (x, y, z, vx, vy, vz, NED); samples whose
  ``xy_valid``, ``z_valid``, ``v_xy_valid`` or ``v_z_valid`` is false are skipped.
* ``ServoOutput`` (port 0) from ``actuator_outputs`` instance 0, the main outputs. Its values are PWM µs
  in PX4 up to now (900 disarmed, PWM_MAIN_MIN..MAX armed), and are passed on. Should they be
  normalised (all within [-1, 1]) they are converted ``min + clip(u, 0, 1) * (max - min)`` with
  ``PWM_MAIN_MIN<n>``/``PWM_MAIN_MAX<n>``, else ``PWM_MAIN_MIN``/``PWM_MAIN_MAX``, else 1000/2000 µs, so
  that the pipeline sees µs as in MAVLink's SERVO_OUTPUT_RAW. Where the control-allocation parameters
  ``PWM_MAIN_FUNC<n>`` (101 = motor 1 … 112 = motor 12) put the motors on other channels than 1..n, the
  channels are reordered so that ``pwm_us[i]`` is motor i + 1 in PX4's order (the other channels follow
  in their own order). Without ``actuator_outputs`` (or without a motor on the main outputs),
  ``actuator_motors.control`` (normalised 0..1 in motor order, NaN = disabled → 0 µs) is converted in
  the same way with the limits of each motor's channel. Channels at or past ``noutputs`` are 0 (unused).
  DShot (0, 48..2047) or UAVCAN ESC values in ``actuator_outputs`` are not told apart from PWM µs: they
  are taken as PWM (a warning is logged only for values outside 0..3000).
* ``LandedState`` from ``vehicle_land_detected``: 1 (ON_GROUND) when ``landed``, ``maybe_landed`` or
  ``ground_contact`` is set, else 2 (IN_AIR).
* ``Battery`` from ``battery_status``: ``voltage_filtered_v``, else ``voltage_v``; None when not
  connected, not finite or not positive.

Counted in ``stats.bad`` (and logged once, by reason, when the log is loaded): samples with a value
that is not finite, invalid local positions, dropouts pyulog found (each named in a warning), the file
corruption flag and a file that ends in the middle of a message (truncated). Attitudes skipped for want
of a rate sample are not bad data and are only counted in :attr:`UlogSource.skipped`.

The modules: :mod:`.source` (:class:`UlogSource`: parsing the file, checking it, merging the records in
time order), :mod:`.topics` (which topic each record is made of, and how) and :mod:`.facts` (the vehicle
the log is of: its heartbeats and arming, the faults the log records, :class:`UlogInfo`).
"""

from __future__ import annotations

from .facts import FaultEvent, UlogInfo
from .source import (
    GYRO_FALLBACK,
    MAX_ULOG_BYTES,
    NEEDED_FIELDS,
    TOPICS,
    ULOG_MAGIC,
    UlogSource,
    looks_like_ulog,
    ulog_info,
)
from .topics import _channel_order, _motor_channels, _pwm_limits, _servo, quat_to_euler_zyx

__all__ = ["GYRO_FALLBACK", "MAX_ULOG_BYTES", "NEEDED_FIELDS", "TOPICS", "ULOG_MAGIC", "FaultEvent",
           "UlogInfo", "UlogSource", "_channel_order", "_motor_channels", "_pwm_limits", "_servo",
           "looks_like_ulog", "quat_to_euler_zyx", "ulog_info"]
