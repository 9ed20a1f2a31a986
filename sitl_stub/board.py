"""The flight controller's board id (``--board-uid``): what an ArduPilot board tells a ground station
about itself, so that simulated vehicles can be told apart as real ones are.

ArduPilot (``AP_HAL_ChibiOS/Util.cpp``, ``get_system_id``) prints the MCU's 96-bit unique id at boot as
the board's short name and three groups of eight hex digits, each group one 32-bit little-endian word
of the id printed most significant byte first ("CubeOrange 0033001F 31385115 36393632"); it sends that
line as a STATUSTEXT in its banner (``GCS_MAVLINK::send_banner``: at boot, on PARAM_REQUEST_LIST and
on MAV_CMD_DO_SEND_BANNER) and writes it to its DataFlash log. AUTOPILOT_VERSION
(``GCS_MAVLINK::send_autopilot_version``) carries the same id unformatted: ``uid2`` holds the 12 bytes
in the MCU's own order (``get_system_id_unformatted``), the rest zero, and ``uid`` is left 0.

:class:`BoardId` is given the 24 hex digits as the banner line prints them (``--board-uid
001A002F3039511333333539`` gives "sitl_stub 001A002F 30395113 33333539"). Pure: no pymavlink here.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["BOARD_NAME", "BoardId", "parse_board_uid"]

BOARD_NAME = "sitl_stub"
"""The board name of the banner line by default (ArduPilot's CHIBIOS_SHORT_BOARD_NAME, e.g. CubeOrange)."""

_HEX_RE = re.compile(r"[0-9A-Fa-f]{24}")
_NAME_RE = re.compile(r"[\x21-\x7e]{1,23}")  # ArduPilot keeps at most 23 characters of the board name
UID2_LEN = 18  # AUTOPILOT_VERSION.uid2


@dataclass(frozen=True)
class BoardId:
    """A board's unique id as the banner prints it (``hex``: 24 upper-case hex digits) and its name."""

    hex: str
    name: str = BOARD_NAME

    def __post_init__(self) -> None:
        if not isinstance(self.hex, str) or not _HEX_RE.fullmatch(self.hex):
            raise ValueError(f"board uid: expected 24 hex digits (96 bits, as ArduPilot prints the MCU id: "
                             f"e.g. 001A002F3039511333333539), got {self.hex!r}")
        if not isinstance(self.name, str) or not _NAME_RE.fullmatch(self.name):
            raise ValueError(f"board name: expected 1 to 23 printable ASCII characters without spaces, "
                             f"got {self.name!r}")
        object.__setattr__(self, "hex", self.hex.upper())

    @property
    def groups(self) -> tuple[str, str, str]:
        """The three 8-digit groups of the banner line."""
        return self.hex[0:8], self.hex[8:16], self.hex[16:24]

    @property
    def text(self) -> str:
        """The banner line: "sitl_stub 001A002F 30395113 33333539" (at most 47 characters)."""
        return " ".join((self.name, *self.groups))

    @property
    def raw(self) -> bytes:
        """The 12 bytes of the id in the MCU's order (each printed group is a little-endian word)."""
        return b"".join(bytes.fromhex(g)[::-1] for g in self.groups)

    @property
    def uid2(self) -> tuple[int, ...]:
        """AUTOPILOT_VERSION.uid2 as ArduPilot fills it: the raw id, then zeros."""
        return tuple(self.raw) + (0,) * (UID2_LEN - len(self.raw))


def parse_board_uid(text: str, name: str = BOARD_NAME) -> BoardId:
    """``--board-uid HEX`` (24 hex digits; spaces, as in the banner line, are allowed) -> BoardId;
    ValueError naming what is wrong."""
    return BoardId("".join(str(text).split()), name)
