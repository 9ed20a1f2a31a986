"""A MAVLink packet decoder for replaying tlogs, 3–4× faster than pymavlink's ``MAVLink.decode`` and
giving the same messages.

pymavlink spends ~8 µs of CPU on each packet (a header object, bytearray copies, the CRC object, a
generic reorder loop, the message class's constructor); this decoder ~2.4 µs, and a replay's whole
input side (framing, records, loss counting) went from ~27 to ~16 µs a packet on a simulator flight,
from ~14.5 to ~6 µs on real tlogs, where most packets are of types the records do not use.

Here each message id gets, on first sight, a :class:`MessageSpec` derived from the dialect's own
generated class (``unpacker``, ``orders``, ``lengths``, ``fieldnames``, ``fieldtypes``, ``crc_extra``:
nothing is typed by hand), and a packet is one header ``unpack_from``, the CRC and one payload
``unpack_from`` straight out of the file's mmap.

What it does exactly as ``MAVLink.decode`` (pymavlink 2.4.x) with no signing key set up, which is how
:class:`~mavhealth.ingest.tlog.TlogSource` used it:

- MAVLink 1 and 2; the CRC-16/MCRF4XX over header and payload plus the message's ``crc_extra``, with
  pymavlink's own CRC function, and pymavlink's ``MAV_IGNORE_CRC`` switch;
- a payload shorter than the message (MAVLink 2 trims trailing zeros) is zero-padded, a longer one cut;
- a signed packet (13-byte signature block) is framed and its signature ignored: with no key pymavlink
  checks nothing and marks the message unsigned (``get_signed()`` False); checking signatures is for a
  live link (:mod:`mavhealth.ingest.signing`), not for a recording;
- fields in ``fieldnames`` order, arrays as lists, a char array as the ``str`` before its first NUL
  (ASCII, undecodable bytes replaced), as the generated constructors make it;
- a message id the dialect does not know is not an error and is not CRC-checked: it is an
  ``UNKNOWN_<id>`` message with an all-zero header (system 0, component 0, sequence 0), as pymavlink's
  ``MAVLink_unknown`` is — so the loss counter sees it under sender (0, 0), as it did.

A decoder made with ``decode_ids`` decodes only those ids up front; the others are framed, CRC-checked
and given as :class:`Undecoded` (type, sender, sequence: what the loss counter needs), whose fields are
decoded only if something asks for them. The messages are :class:`FastMessage` objects, which answer
what the project asks of a pymavlink message (fields as attributes, ``get_type``, ``get_srcSystem``,
``get_srcComponent``, ``get_seq``, ``get_msgId``, ``get_header``, ``to_dict``, ``_timestamp``).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Iterable

from ..dialect import mavlink
from .decode import USED

# after the marker: len, incompat flags, compat flags, seq, system, component, id (low 16 bits, high 8)
_V2_HEADER = struct.Struct("<BBBBBBHB")
_V1_HEADER = struct.Struct("<BBBBB")  # after the marker: len, seq, sys, comp, id
MARKER_V1 = mavlink.PROTOCOL_MARKER_V1
SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN

# the ids of the messages mavhealth reads (mavhealth.ingest.decode.USED), the ones a replay decodes
USED_IDS = frozenset(mid for mid, cls in mavlink.mavlink_map.items() if cls.msgname in USED)


def _crc_function() -> Callable[[bytes], int]:
    """The CRC pymavlink's dialect computes (``x25crc``: fastcrc's ``mcrf4xx`` when installed, else its
    pure-Python loop), of header, payload and ``crc_extra`` in one buffer (one call: half the cost)."""
    mcrf4xx = getattr(mavlink, "mcrf4xx", None)
    if mcrf4xx is not None:
        return lambda buf: mcrf4xx(buf, 0xFFFF)
    return lambda buf: mavlink.x25crc(buf).crc


_crc = _crc_function()


def _text(raw: bytes) -> str:
    """A char array as the generated constructors make it: up to its first NUL, ASCII, bad bytes replaced."""
    return raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")


class MessageSpec:
    """How to decode one message id, derived from the dialect's generated class ``cls``.

    ``values(payload_tuple)`` turns the struct's tuple (wire order: largest types first) into the field
    values in ``fieldnames`` order, the way ``MAVLink.decode`` does: an array of length > 1 becomes a
    list, a char array one string. ``message`` is the :class:`FastMessage` subclass of the id."""

    __slots__ = ("msgid", "name", "fieldnames", "size", "struct", "crc_extra", "values", "message")

    def __init__(self, msgid: int, cls):
        self.msgid = msgid
        self.name: str = cls.msgname
        self.fieldnames: tuple[str, ...] = tuple(cls.fieldnames)
        self.struct: struct.Struct = cls.unpacker
        self.size: int = cls.unpacker.size
        self.crc_extra = bytes((cls.crc_extra,))
        self.values = self._values_function(cls)
        self.message: type[FastMessage] = _message_class(self)

    def _values_function(self, cls) -> Callable[[tuple], tuple]:
        orders, lengths = list(cls.orders), list(cls.lengths)
        chars = [i for i, t in enumerate(cls.fieldtypes) if t == "char"]  # packed as one "Ns" item each
        n = len(self.fieldnames)
        if sum(lengths) == len(lengths):  # no arrays but strings: a reorder
            if orders == list(range(n)):
                pick = tuple
            elif n == 1:
                pick = lambda t, k=orders[0]: (t[k],)  # noqa: E731
            else:
                pick = operator.itemgetter(*orders)
        else:  # (offset in the struct's tuple, length, or 0 for one value) of each field
            where = []
            for i, order in enumerate(orders):
                length = lengths[order]
                where.append((sum(lengths[:order]), 0 if length == 1 or i in chars else length))

            def pick(t, where=tuple(where)):
                return tuple(t[k] if not m else list(t[k:k + m]) for k, m in where)

        if not chars:
            return pick

        def with_text(t, pick=pick, chars=tuple(chars)):
            v = list(pick(t))
            for i in chars:
                v[i] = _text(v[i])
            return tuple(v)

        return with_text


class FastMessage:
    """A decoded MAVLink message, standing in for pymavlink's ``MAVLink_message``: fields as
    attributes (same names, same values), and the accessors the project calls.

    Each message id has its own subclass (:func:`_message_class`) whose fields are slots, filled by one
    tuple assignment: building a message costs ~0.3 µs where filling an instance dict cost ~3 µs."""

    __slots__ = ("_values", "_hdr", "_msgbuf", "_timestamp", "__dict__")  # __dict__: set what you like
    _spec: MessageSpec  # of the subclass
    _signed = False  # no key: as pymavlink without signing set up
    _link_id = None

    def __init__(self, values: tuple, header: tuple, msgbuf: bytes):
        self._values = values
        self._hdr = header  # (incompat flags, compat flags, payload length, seq, system, component)
        self._msgbuf = msgbuf
        self._timestamp: float | None = None

    def get_type(self) -> str:
        return self._spec.name

    def get_msgId(self) -> int:
        return self._spec.msgid

    def get_seq(self) -> int:
        return self._hdr[3]

    def get_srcSystem(self) -> int:
        return self._hdr[4]

    def get_srcComponent(self) -> int:
        return self._hdr[5]

    def get_signed(self) -> bool:
        return self._signed

    def get_link_id(self):
        return self._link_id

    def get_fieldnames(self) -> list[str]:
        return list(self._spec.fieldnames)

    def get_msgbuf(self) -> bytearray:
        return bytearray(self._msgbuf)

    def get_crc(self) -> int | None:
        sig = SIGNATURE_LEN if self._hdr[0] & SIGNED else 0
        return int.from_bytes(self._msgbuf[len(self._msgbuf) - 2 - sig:len(self._msgbuf) - sig], "little")

    def get_header(self):
        incompat, compat, mlen, seq, sysid, compid = self._hdr
        return mavlink.MAVLink_header(self._spec.msgid, incompat, compat, mlen, seq, sysid, compid)

    def to_dict(self) -> dict:
        """As pymavlink's: the type under ``mavpackettype``, then the fields in order."""
        d = {"mavpackettype": self._spec.name}
        d.update(zip(self._spec.fieldnames, self._values, strict=True))
        return d

    def __repr__(self) -> str:
        fields = ", ".join(f"{k} : {v}" for k, v in zip(self._spec.fieldnames, self._values, strict=True))
        return f"{self._spec.name} {{{fields}}}"


def _message_class(spec: MessageSpec) -> type[FastMessage]:
    """The :class:`FastMessage` subclass of one message id: its fields are slots, and its ``__init__``
    sets them all in one tuple assignment (generated, as ``collections.namedtuple`` generates its code;
    the field names are the dialect's, all identifiers)."""
    if not all(name.isidentifier() and not name.startswith("_") for name in spec.fieldnames):
        raise ValueError(f"{spec.name}: field names {spec.fieldnames} cannot be attributes")
    targets = "".join(f"self.{name}, " for name in spec.fieldnames)
    code = (f"def __init__(self, values, header, msgbuf):\n"
            f"    ({targets}) = values\n"
            f"    self._values, self._hdr, self._msgbuf, self._timestamp = values, header, msgbuf, None\n")
    namespace: dict = {}
    exec(code, namespace)  # noqa: S102 - field names of the dialect's generated classes, checked above
    return type(f"Fast_{spec.name}", (FastMessage,), {"__slots__": spec.fieldnames, "_spec": spec,
                                                       "__init__": namespace["__init__"],
                                                       "__module__": __name__})


class Undecoded(FastMessage):
    """A packet framed and CRC-checked whose fields were not decoded up front (a message id outside the
    decoder's ``decode_ids``): its type, sender and sequence number, which is all the records and the
    loss counter need. Should anything ask for a field or ``to_dict()`` all the same (a recorder of
    every input, say), the payload is decoded then, once, from the packet kept."""

    __slots__ = ("_spec", "_full")

    def __init__(self, spec: MessageSpec, header: tuple, msgbuf: bytes):
        self._spec = spec
        self._full: FastMessage | None = None
        super().__init__((), header, msgbuf)

    def decoded(self) -> FastMessage:
        """The message with its fields."""
        if self._full is None:
            at = 6 if self._msgbuf[0] == MARKER_V1 else 10
            values = _fields(self._spec, self._msgbuf, at, self._hdr[2])
            self._full = self._spec.message(values, self._hdr, self._msgbuf)
            self._full._timestamp = self._timestamp
        return self._full

    def __getattr__(self, name: str):  # called only for what the instance lacks: the fields
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.decoded(), name)

    def to_dict(self) -> dict:
        return self.decoded().to_dict()


class UnknownMessage(FastMessage):
    """A message id the dialect does not know: pymavlink's ``MAVLink_unknown`` (type ``UNKNOWN_<id>``,
    the packet as ``data``, and a header of zeros: system 0, component 0, sequence 0)."""

    __slots__ = ("_spec", "data")

    def __init__(self, msgid: int, msgbuf: bytes):
        self._spec = _UnknownSpec(msgid)
        self.data = bytearray(msgbuf)
        super().__init__((self.data,), (0, 0, 0, 0, 0, 0), msgbuf)

    def get_crc(self) -> None:
        return None


class _UnknownSpec:
    __slots__ = ("msgid", "name", "fieldnames")

    def __init__(self, msgid: int):
        self.msgid = mavlink.MAVLINK_MSG_ID_UNKNOWN
        self.name = f"UNKNOWN_{msgid}"
        self.fieldnames = ("data",)


class FastDecoder:
    """Decodes framed MAVLink packets out of a buffer (bytes or an mmap).

    ``decode_ids``: the message ids to decode fully (default: every id of the dialect); other known ids
    are CRC-checked and given as :class:`Undecoded`."""

    def __init__(self, decode_ids: Iterable[int] | None = None):
        self._specs: dict[int, MessageSpec] = {}
        self._decode_ids = None if decode_ids is None else frozenset(decode_ids)
        self._ignore_crc = bool(mavlink.MAVLINK_IGNORE_CRC)

    def spec(self, msgid: int) -> MessageSpec | None:
        """The spec of a message id (None: the dialect does not know it)."""
        spec = self._specs.get(msgid)
        if spec is None:
            cls = mavlink.mavlink_map.get(msgid)
            if cls is None:
                return None
            spec = self._specs[msgid] = MessageSpec(msgid, cls)
        return spec

    def decode(self, data, start: int, end: int) -> FastMessage | None:
        """The packet ``data[start:end]`` as a message, or None where ``MAVLink.decode`` raises (a bad
        CRC). The caller has framed it: a marker at ``start``, and ``end`` from its length byte and
        signature flag (``TlogSource`` frames it so)."""
        if data[start] == MARKER_V1:
            mlen, seq, sysid, compid, msgid = _V1_HEADER.unpack_from(data, start + 1)
            incompat = compat = 0
            payload = start + 6
        else:
            mlen, incompat, compat, seq, sysid, compid, low, high = _V2_HEADER.unpack_from(data, start + 1)
            msgid = low | high << 16
            payload = start + 10
        msgbuf = data[start:end]
        spec = self._specs.get(msgid) or self.spec(msgid)
        if spec is None:
            return UnknownMessage(msgid, msgbuf)
        crc_at = payload + mlen - start
        crc = msgbuf[crc_at] | msgbuf[crc_at + 1] << 8
        if crc != _crc(msgbuf[1:crc_at] + spec.crc_extra) and not self._ignore_crc:
            return None
        header = (incompat, compat, mlen, seq, sysid, compid)
        if self._decode_ids is not None and msgid not in self._decode_ids:
            return Undecoded(spec, header, msgbuf)
        return spec.message(_fields(spec, data, payload, mlen), header, msgbuf)


def _fields(spec: MessageSpec, buf, at: int, mlen: int) -> tuple:
    """The field values of the ``mlen``-byte payload at ``buf[at:]``: zero-padded to the message's size
    when shorter (MAVLink 2 trims trailing zero bytes), cut to it when longer, as pymavlink does."""
    if mlen >= spec.size:
        t = spec.struct.unpack_from(buf, at)
    else:
        t = spec.struct.unpack(buf[at:at + mlen] + bytes(spec.size - mlen))
    return spec.values(t)
