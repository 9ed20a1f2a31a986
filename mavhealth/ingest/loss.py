"""pymavlink messages → ``(record, raw)`` pairs, counting what is bad and what the link lost: the
packets each sender lost, from its MAVLink sequence numbers (:class:`_SeqLoss`), in
``stats.seq_received`` / ``stats.seq_lost``. Every MAVLink source (a tlog, a live link, the MAVProxy
module) decodes through :func:`decode_stream`; the message becomes a
:class:`~mavhealth.ingest.records.Raw` here, at the boundary.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from typing import ClassVar

from ..events import InputStats
from .decode import USED, BadMessage, decode, raw_of
from .records import Raw, Record

log = logging.getLogger("mavhealth.ingest.sources")  # the name it had before the split: kept for -v output


class _SeqLoss:
    """Packets a sender's link lost, from its uint8 sequence number and the time its ATTITUDE carries.

    A jump of the sequence number by k means k − 1 lost, modulo 256: a burst of 300 lost looks like 44.
    Between two of the sender's ATTITUDE messages the sum of the jumps is the loss modulo 256 whatever
    the order (a swapped pair adds 1 + 254 + 1 ≡ 0); the number of packets the sender sends per second
    of its own time (learnt from stretches whose loss is unambiguous) says how many should have come,
    which picks the multiple of 256. Without a rate (the first second, a time going back) the loss is
    the residue, taken in −``REORDER``…255 − ``REORDER`` (a packet overtaken across the boundary of a
    stretch gives −1 there and +1 in the next) when it is below 128; a larger residue is a restarted
    counter (the sender rebooted: a jump from 49 to 0 is not 206 lost) or cannot be told from one, and
    only the jumps below 128 count."""

    TAU_S: ClassVar[float] = 10.0  # the rate is learnt over about this much of the sender's time
    REORDER: ClassVar[int] = 8

    def __init__(self) -> None:
        self.seq: int | None = None
        self.modsum = 0  # Σ jumps since the last ATTITUDE (the loss modulo 256)
        self.plain = 0  # Σ of those jumps below 128
        self.received = 0  # packets since the last ATTITUDE
        self.t_ms: int | None = None
        self.pkts = 0.0  # decayed packets and seconds of unambiguous stretches: the rate
        self.secs = 0.0
        self.total = 0  # the loss counted so far (signed: see the class docstring)

    def packet(self, seq: int) -> None:
        if self.seq is not None:
            jump = (seq - self.seq - 1) & 0xFF
            self.modsum += jump
            if jump < 128:
                self.plain += jump
        self.seq = seq
        self.received += 1

    def _residue(self) -> int:
        r = self.modsum % 256
        r = r - 256 if r >= 256 - self.REORDER else r
        return r if r < 128 else self.plain

    def attitude(self, t_ms: int) -> int:
        """Close the stretch since the sender's last ATTITUDE; returns the packets it lost."""
        lost = self._residue()
        dt_s = (t_ms - self.t_ms) / 1000 if self.t_ms is not None else 0.0
        if 0 < dt_s <= 60.0 and self.secs >= 1.0:
            expected = self.pkts / self.secs * dt_s - self.received
            k = round((expected - self.modsum) / 256)
            if self.modsum + 256 * k >= -self.REORDER:
                lost = self.modsum + 256 * k
        if dt_s > 0 and abs(lost) < 64:  # unambiguous: learn the rate from it
            decay = math.exp(-dt_s / self.TAU_S)
            self.pkts = self.pkts * decay + self.received + lost
            self.secs = self.secs * decay + dt_s
        self.t_ms = t_ms
        self.modsum = self.plain = self.received = 0
        return lost

    def flush(self) -> int:
        """The loss of the stretch after the last ATTITUDE (no time to check it by)."""
        lost = self._residue()
        self.modsum = self.plain = self.received = 0
        return lost


def decode_stream(msgs, stats: InputStats, senders: dict | None = None,
                  keep_unused: bool = False) -> Iterator[tuple[Record | None, Raw]]:
    """Decode pymavlink messages, counting the bad and the lost; yields (record, the message as a
    :class:`~mavhealth.ingest.records.Raw`).

    Loss is counted per sender (system and component) from its MAVLink sequence number
    (:class:`_SeqLoss`). Without this, 15 % of packets lost on a flooded link showed as 'gaps 0, bad 0'.
    A caller that decodes one message at a time keeps ``senders`` (from :func:`loss_counters`) across
    calls and calls :func:`flush_loss` at the end. ``keep_unused``: a message of a type the records do not
    use is yielded too, as ``(None, raw)`` (for ``--record all``: every message into the MCAP); it is
    not counted in ``stats.messages``, which counts the messages mavhealth reads."""
    own = senders is None
    if senders is None:
        senders = {}
    received = stats.seq_received

    try:
        for msg in msgs:
            t = msg.get_type()
            if t == "BAD_DATA":
                stats.bad += 1
                continue
            key = (msg.get_srcSystem(), msg.get_srcComponent())
            sender = senders.get(key)
            if sender is None:
                sender = senders[key] = _SeqLoss()
            sender.packet(msg.get_seq())
            received[key] = received.get(key, 0) + 1
            if t == "ATTITUDE":
                t_ms = getattr(msg, "time_boot_ms", None)
                if isinstance(t_ms, int):
                    _book(stats, key, sender, sender.attitude(t_ms))
            if t not in USED:
                if keep_unused:
                    yield None, raw_of(msg)
                continue
            try:
                rec = decode(msg)
            except BadMessage as exc:
                stats.bad += 1
                if stats.bad <= 5:
                    log.warning("skipped: %s", exc)
                continue
            stats.messages += 1
            yield rec, raw_of(msg)
    finally:
        if own:
            flush_loss(senders, stats)


def _book(stats: InputStats, key: tuple[int, int], sender: _SeqLoss, n: int) -> None:
    """A stretch's loss into the sender's running total (signed: a reordering can give −1 in one stretch
    and +1 in the next) and into ``stats.seq_lost``, never below 0."""
    if n:
        sender.total += n
        stats.seq_lost[key] = max(0, sender.total)


def loss_counters() -> dict:
    """Per-sender loss state for :func:`decode_stream` fed one message at a time."""
    return {}


def flush_loss(senders: dict, stats: InputStats) -> None:
    """Count the loss after each sender's last ATTITUDE (no later time to check it by)."""
    for key, sender in senders.items():
        _book(stats, key, sender, sender.flush())
