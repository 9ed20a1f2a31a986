"""What each record was made of, for the log: every source yields ``(record, Raw)``."""

from __future__ import annotations

from typing import Any, Final


class Raw:
    """What a record was made of. ``type`` is the message's type name (a MAVLink message, a DataFlash
    message type, a ULog topic or ``parameter``; ``HEARTBEAT`` for the heartbeats a log reader makes),
    ``fields`` its fields as plain Python values, in the message's order (a MAVLink message's
    ``to_dict()`` less ``mavpackettype``).

    Read-only, compared and printed as the frozen dataclass it was. Not a dataclass: one is made for
    every message read, which the compiled modules (mavhealth/_native.py) do in a fraction of the time
    a frozen dataclass's ``__init__`` takes."""

    def __init__(self, type: str, fields: dict | None, _msg: Any = None) -> None:  # noqa: A002 - its name
        """``fields`` None: taken from the message ``_msg`` when first asked for (:class:`MessageRaw`)."""
        if fields is None and _msg is None:
            raise TypeError("Raw: fields, or the message to take them from")
        self._type: Final = type
        self._fields: dict | None = fields
        self._msg: Final[Any] = _msg

    @property
    def type(self) -> str:
        return self._type

    @property
    def fields(self) -> dict:
        fields = self._fields
        if fields is None:  # a MessageRaw's, asked for the first time
            fields = self._msg.to_dict()
            fields.pop("mavpackettype", None)
            self._fields = fields
        return fields

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):  # as the dataclass compared: a MessageRaw is not a Raw
            return NotImplemented
        return self.type == other.type and self.fields == other.fields

    __hash__ = None  # type: ignore[assignment]  # its fields are a dict, as the dataclass's were

    def __repr__(self) -> str:
        return f"Raw(type={self.type!r}, fields={self.fields!r})"


class MessageRaw(Raw):
    """A :class:`Raw` of a decoded message whose fields are taken (``to_dict()`` less ``mavpackettype``)
    only when asked for: a run that records no inputs never asks, and that was a dict per message."""

    def __init__(self, msg: Any) -> None:
        super().__init__(msg.get_type(), None, msg)
