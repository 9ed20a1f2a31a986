"""Which vehicle of the fleet a flight was flown by: its key in the history.

In this order, the first the log allows (the flight row's ``vehicle_from`` says which):

1. ``uid`` — the flight controller's unique id: ArduPilot's BRD_SERIAL_NUM when set or a ULog's
   ``sys_uuid`` (:func:`mavhealth.identity.vehicle_identity`), else the board id line ArduPilot writes at
   boot ("CUAVv5Nano 001A002F 30395113 33333539") or AUTOPILOT_VERSION's ``uid`` / ``uid2``
   (:mod:`.logmeta`). Key ``uid:<id>``. One board moved to another airframe stays one vehicle.
2. ``sysid+frame`` — SYSID_THISMAV (PX4: MAV_SYS_ID) and the frame (FRAME_CLASS / FRAME_TYPE, PX4's
   SYS_AUTOSTART / CA_ROTOR_COUNT): key ``sysid:<n> <frame>``. Most vehicles keep the default
   SYSID_THISMAV 1, so two quads of one fleet that both do are one vehicle here: give each its own
   sysid, or ``--vehicle-id``.
3. ``folder`` — the name of the folder the log is in: key ``folder:<name>``.

``--vehicle-id ID`` overrides all three (``given``; the key is ID itself).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..identity import VehicleIdentity


@dataclass(frozen=True)
class VehicleKey:
    vehicle_id: str
    vehicle_from: str  # "uid", "sysid+frame", "folder" or "given"
    uid: str = ""
    sysid: int | None = None
    frame: str = ""
    folder: str = ""


def vehicle_key(identity: VehicleIdentity, path: str | Path, board_id: str = "",
                given: str | None = None) -> VehicleKey:
    """The key of the vehicle that flew the log at ``path`` (see the module docstring). ``board_id``:
    :attr:`.logmeta.LogMeta.board_id`; ``given``: ``--vehicle-id``."""
    if given:
        return VehicleKey(given, "given")
    uid = identity.uid or board_id
    if uid:
        return VehicleKey(f"uid:{uid}", "uid", uid=uid)
    frame = identity.frame_name
    if identity.sysid is not None and frame:
        return VehicleKey(f"sysid:{identity.sysid} {frame}", "sysid+frame", sysid=identity.sysid, frame=frame)
    folder = Path(path).parent.name or str(Path(path).parent)
    return VehicleKey(f"folder:{folder}", "folder", folder=folder)
