"""ArduPilot DataFlash (``.bin``) logs → the project's records, read with pymavlink's ``DFReader``.

A DataFlash log is what the autopilot writes to its SD card: no MAVLink, no HEARTBEAT, its own message
types with ``TimeUS`` (µs since boot), or ``TimeMS`` (ms) in ArduCopter 3.1–3.3 logs, whose PARM and EV
have no time field (they take the time of the message before them). A log whose ATT or RCOU has neither
is refused with an :class:`InputError` naming what is missing, as is pymavlink's text ``.log`` format
(not read). :class:`DataflashSource` turns them into the records of
:mod:`mavhealth.ingest.records`, in vehicle-time order, as ``(record, raw)`` pairs like
:class:`~mavhealth.ingest.sources.TlogSource` (``raw`` a :class:`~mavhealth.ingest.records.Raw`):

* ``Attitude`` per ATT (Roll, Pitch, Yaw in degrees → rad — raw integer centidegrees where the format
  has no multiplier —, Yaw 0..360 wrapped to (−π, π]), with the
  body rates of the RATE message (R, P, Y: the measured rates in deg/s; RDes… are the desired ones) or,
  in a log without RATE (3.x logs), of IMU instance 0 (GyrX/Y/Z, rad/s). ArduCopter writes RATE right
  after ATT in the same loop (11–160 µs later in the logs we have), so the rate sample used is the one
  *nearest* in time among the latest before the ATT and the first after it (within 20 ms); "the latest"
  alone would be one logging period (100 ms at the 10 Hz these logs have) stale. No rate sample yet:
  no Attitude.
* ``LocalPosition`` per XKF1 of core 0 (EKF3), or NKF1 (EKF2) in a log without XKF1, or EKF1 (the
  EKF of 3.1–3.3) unless AHRS_EKF_USE is 0 (that EKF then did not fly the vehicle and its estimate may
  have diverged unnoticed, as in the 2014 Erle logs). None of them: no LocalPosition, and the aligner
  makes attitude-only steps.
* ``ServoOutput`` per RCOU (C1..C14, Ch1..Ch12 of 3.2/3.3 or Chan1..Chan8 of 3.0/3.1, as 16 channels,
  missing ones 0; a non-motor channel outside 0..3000 µs — the uninitialised outputs of 3.x logs — is 0).
  A motor on an output above 14 (SERVO15..SERVO32_FUNCTION 33..40) is in RCO2 (C15..C18) or RCO3
  (C19..C32), which ArduPilot writes right after RCOU, each only while one of its outputs is enabled:
  then each RCOU is combined with the RCO2/RCO3 of its output cycle (≤ 2 ms after it) into one
  ServoOutput of 32 channels (outputs 1..32, 0 where not logged) at the RCOU's time; an RCOU without the
  message a motor is read from is dropped and counted bad, and a log without that message at all is
  refused (:class:`InputError` naming the SERVOn_FUNCTION). Logs whose motors are all on outputs 1..14
  give 16-channel outputs from RCOU alone.
* ``ParamValue`` per PARM, all of them in log order (mid-flight changes included).
* ``Battery`` per BAT instance 0 (Volt), or CURR in older logs (int16 centivolts in 3.x); 0 V means
  "not reported" (None).
* ``Heartbeat``: synthesised, sysid 1 compid 1, autopilot 3 (ARDUPILOTMEGA); one before every other
  record, one at every arming change, one per second of log time. MAV_TYPE from FRAME_CLASS (1 QUAD →
  QUADROTOR, 2 HEXA → HEXAROTOR, 3 OCTA and 4 OCTAQUAD → OCTOROTOR, 5 Y6 → HEXAROTOR as ArduCopter itself
  reports it, though its coaxial pairs are not the flat hexa the model assumes; any other class →
  GENERIC, so the monitor refuses the vehicle with its clear message). FRAME_CLASS missing or 0: the
  number of motor outputs (SERVOn_FUNCTION 33..40, 4/6/8), else the "Frame: QUAD…" text message that
  ArduCopter 3.x logs (it had no FRAME_CLASS parameter), else the number of leading RCOU channels at
  exactly the spin-armed PWM (4/6/8) — armed at idle every motor outputs it.
* Armed: from the arming events, ARM.ArmState (newer logs) and EV Id 10 ARMED / 11 DISARMED (both kinds
  are in newer logs, at the same time; either changes the state). A log whose first arming event is a
  disarm, or that has none, started armed (ArduPilot opens the log file at arming and the ARM record
  is often lost, as in the rrc_ftc logs): it counts as armed from the first RCOU in which every motor
  output is at or above the spin-when-armed PWM, ``MOT_PWM_MIN + MOT_SPIN_ARM·(MOT_PWM_MAX −
  MOT_PWM_MIN)`` (RC3_MIN/RC3_MAX when MOT_PWM_MIN/MAX are 0, as ArduCopter does; 3.x: ``RC3_MIN +
  MOT_SPIN_ARMED``; 1 µs rounding allowed), until a disarm event.
* No ``LandedState``: DataFlash has no landed state (EV 17/18/28 are land-detector events; not used).

The log is read twice: a first pass over PARM, MSG, ARM and EV only (about 1 % of a log) finds the frame
and the first arming event, so that the Heartbeat comes before the parameters (the monitor ignores
records of a vehicle it has not seen a heartbeat from, and FRAME_CLASS is logged after the MOT_*
parameters). Both passes use ``recv_match`` with a type list, which jumps through DFReader's offset
index instead of parsing every message.

Order: DataFlash is written almost in time order (XKF1 arrives up to 2 ms late); records go through a
reorder buffer of 0.1 s and come out sorted by ``TimeUS``; ties: ParamValue/Heartbeat/Battery, then
ServoOutput, LocalPosition, Attitude. A record more than 0.1 s out of order is dropped and counted bad.

Corrupt data: DFReader skips bytes that are not a message, but its index *stops* at the first header
with a type no FMT defined, and a corrupt FMT replaces a type's format (or makes its constructor raise);
where its index skipped bytes or ends early, the index is rebuilt (:func:`.reader._index`: unknown types
skipped, the first definition of a type kept). The regions skipped are counted in ``stats.bad``, as are
messages with NaN, infinite or implausible fields (angles beyond ±180°/±90°, rates > 40 rad/s, motor PWM
outside 0..3000 µs) and messages whose time jumps implausibly (:func:`.read._timed`: more than 1 s ahead and
not confirmed by the next 3, or more than 0.1 s behind). Should pymavlink raise all the same, the
records read are kept and ``stats.stopped`` says where and why; it also says so when the records span
much less vehicle time than the file covers (``span_s`` vs ``file_span_s``). A partial
last message is normal (logs are written in blocks) and not counted. pymavlink's indexer writes a line
per skipped byte to the process's stderr (C ``fprintf``); that is silenced while the index is built.
Memory: DFReader keeps an offset index of every message (≈ 40 bytes each, ~1 MB for a 2 MB log) — files
over :data:`MAX_DATAFLASH_BYTES` are refused; what this package holds beyond that is bounded by the
reorder window.

The modules: :mod:`.source` (:class:`DataflashSource`: both passes, the Heartbeats), :mod:`.reader`
(DFReader: opening a log, its offset index and its repair), :mod:`.facts` (the first pass: what the log
is), :mod:`.frame` (the frame and the spin-arm PWM), :mod:`.outputs` (which messages and fields the motor
outputs are in) and :mod:`.read` (the second pass: messages → records, in time order).
"""

from __future__ import annotations

from .facts import LogFacts
from .frame import FRAME_CLASS_NAMES, FRAME_MAV_TYPE
from .outputs import N_OUTPUTS, N_SERVO, OUTPUT_GROUPS
from .source import DATAFLASH_MAGIC, MAX_DATAFLASH_BYTES, DataflashSource, looks_like_dataflash

__all__ = ["DATAFLASH_MAGIC", "FRAME_CLASS_NAMES", "FRAME_MAV_TYPE", "MAX_DATAFLASH_BYTES", "N_OUTPUTS",
           "N_SERVO", "OUTPUT_GROUPS", "DataflashSource", "LogFacts", "looks_like_dataflash"]
