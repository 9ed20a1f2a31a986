"""What the pipeline produces, in the order it happens; sinks consume these.

Times are seconds of vehicle boot time (``t_s``). Motors are numbered from 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Final, Protocol

from mypy_extensions import mypyc_attr

GATE_STATES = ("disarmed", "ground", "airborne")
LEVELS = ("ok", "warning", "critical")
NOT_JUDGED_MARK = "—"  # what tables and status lines show for a motor not judged (never 0.00)

# why a motor is not judged at a step (Estimate.not_judged)
NOT_JUDGED_SETTLING = "filter settling after a (re)start"
NOT_JUDGED_WINDOW = "steady window not yet full"
NOT_JUDGED_FLOOR = "output at its floor: LOE unobservable"
NOT_JUDGED_BALANCE = "the flight's balance does not see it weak: model mismatch"
NOT_JUDGED_LOST = "another motor of this quad was lost"
NOT_JUDGED_LOST_SHARE = "another motor was lost: how the others share its load is not unique"


# mypyc (this module is compiled with the per-step ones, mavhealth/_native.py): the dataclasses below
# stay plain Python classes, so that a sink is handed what was made, wrong types included, and says what
# is wrong itself; only Estimate, made every step, is a native class.
_ESTIMATE_FIELDS = ("t_s", "loe", "loe_std", "adapt", "gate", "state", "nis", "degraded", "basis",
                    "loe_step", "not_judged")


class Estimate:
    """One filter step: per-motor LOE, its standard deviation, the adaptive factor, the gate state and
    the estimated vehicle state [N, E, D (m), roll, pitch, yaw (rad), vN, vE, vD (m/s),
    roll/pitch/yaw Euler rates (rad/s)]. While the gate is not ``airborne`` the LOE is frozen (the last
    airborne value) and ``state`` is the latest measurement.

    - ``t_s`` (float), ``loe`` / ``loe_std`` (tuples of floats, one per motor), ``adapt`` (float),
      ``gate`` (one of :data:`GATE_STATES`), ``state`` (12 floats), ``nis`` (float, 0.0);
    - ``degraded`` (bool, False): the filter diverged and was restarted at this step;
    - ``basis`` ("fast"): what ``loe`` is, "fast" (the filter's estimate this step) or "steady" (the
      10 s median of mavhealth.steady); ``loe_step`` (None: = ``loe``) is the filter's estimate this
      step either way;
    - ``not_judged`` (()): per motor, why it is not judged at this step ("" where it is); ``loe`` and
      ``loe_std`` are NaN there. Empty tuple: every motor judged (or the gate is not airborne: ``loe``
      is then the frozen last airborne value). Reasons are the NOT_JUDGED_* strings above.

    Read-only, compared, hashed and printed as the frozen dataclass it was. Not a dataclass: one is made
    every step, and the compiled modules (mavhealth/_native.py) make a native class's instance in a
    fraction of the time a frozen dataclass's ``__init__`` takes (its ``object.__setattr__`` per field).
    The values are stored as given (Any): the sinks check what they are handed and say what is wrong.
    """

    def __init__(self, t_s: Any, loe: Any, loe_std: Any, adapt: Any, gate: Any, state: Any, nis: Any = 0.0,
                 degraded: Any = False, basis: Any = "fast", loe_step: Any = None, not_judged: Any = ()):
        self._t_s: Final[Any] = t_s
        self._loe: Final[Any] = loe
        self._loe_std: Final[Any] = loe_std
        self._adapt: Final[Any] = adapt
        self._gate: Final[Any] = gate
        self._state: Final[Any] = state
        self._nis: Final[Any] = nis
        self._degraded: Final[Any] = degraded
        self._basis: Final[Any] = basis
        self._loe_step: Final[Any] = loe_step
        self._not_judged: Final[Any] = not_judged

    @property
    def t_s(self) -> Any:
        return self._t_s

    @property
    def loe(self) -> Any:
        return self._loe

    @property
    def loe_std(self) -> Any:
        return self._loe_std

    @property
    def adapt(self) -> Any:
        return self._adapt

    @property
    def gate(self) -> Any:
        return self._gate

    @property
    def state(self) -> Any:
        return self._state

    @property
    def nis(self) -> Any:
        return self._nis

    @property
    def degraded(self) -> Any:
        return self._degraded

    @property
    def basis(self) -> Any:
        return self._basis

    @property
    def loe_step(self) -> Any:
        return self._loe_step

    @property
    def not_judged(self) -> Any:
        return self._not_judged

    def _values(self) -> tuple:
        return (self._t_s, self._loe, self._loe_std, self._adapt, self._gate, self._state, self._nis,
                self._degraded, self._basis, self._loe_step, self._not_judged)

    def __eq__(self, other: object) -> bool:
        if type(other) is not Estimate:
            return NotImplemented
        return self._values() == other._values()

    def __hash__(self) -> int:
        return hash(self._values())

    def __repr__(self) -> str:
        return "Estimate(" + ", ".join(f"{k}={v!r}" for k, v in zip(_ESTIMATE_FIELDS, self._values(),
                                                                   strict=True)) + ")"


@mypyc_attr(native_class=False)
@dataclass(frozen=True, slots=True)
class Alert:
    """A motor's health level changed (or a repeat, rate-limited); ``text`` is the STATUSTEXT (≤ 50 chars)."""

    t_s: float
    motor: int
    level: str
    loe: float
    text: str


@mypyc_attr(native_class=False)
@dataclass(frozen=True, slots=True)
class Notice:
    """Something about the vehicle or the link the user must see now, not a motor's health (ATTITUDE
    stopped: nothing is judged until it comes back). ``text`` is the STATUSTEXT (≤ 50 chars), sent at
    WARNING severity; it is logged on /mavhealth/alert as ``mavhealth/link`` and printed by the CLI."""

    t_s: float
    text: str


@mypyc_attr(native_class=False)
@dataclass(frozen=True, slots=True)
class InputMessage:
    """A decoded input message, for the log: ``name`` is the MAVLink type, ``fields`` its values."""

    t_s: float
    name: str
    fields: dict = field(default_factory=dict)


@mypyc_attr(native_class=False)
@dataclass(frozen=True)
class RunInfo:
    """What a run's summary says about the monitor's side of it, handed over by the monitor
    (:meth:`mavhealth.monitor.HealthMonitor.run_info`) instead of read out of it."""

    vehicle: str | None  # the profile's name (None: the vehicle was never modelled)
    filter_name: str
    n_motors: int | None
    notes: tuple[str, ...]  # what the user must know, then what was on the link
    basis: str | None
    gaps: int
    sysid: int | None
    compid: int | None
    baseline: dict | None = None  # {"source", "loe", "sigma"} of the baseline used
    vehicle_from_log: dict | None = None  # {"taken", "assumed"}: what the profile was built from
    identification: dict | None = None  # the vehicle identified from this flight, or why not
    balance: dict | None = None  # the flight's steady balance, judged (estimate.balance.judge_balance)
    low_rate: bool = False  # the stream was too slow for the filter: judged on the balance alone


@mypyc_attr(native_class=False)
@dataclass
class InputStats:
    """Counts of what arrived: messages used, bad (corrupt, NaN, unusable), gaps (> 0.5 s or reboot)."""

    messages: int = 0
    bad: int = 0
    gaps: int = 0
    stopped: str | None = None  # why reading ended before the log's end (damage a reader could not pass)
    # MAVLink packets received and lost (gaps in the sequence numbers), per (sysid, compid)
    seq_received: dict = field(default_factory=dict)
    seq_lost: dict = field(default_factory=dict)
    # MAVLink 2 signing on a live link (an object with ``as_dict()``: what it let in and dropped), or None
    signing: object | None = None


class Sink(Protocol):
    """Sinks are context managers; ``close`` is called once with the run's summary dict, also after an
    exception or a signal, and must leave whatever the sink wrote complete and readable."""

    def estimate(self, e: Estimate) -> None: ...

    def alert(self, a: Alert) -> None: ...

    def message(self, m: InputMessage) -> None: ...

    def close(self, summary: dict) -> None: ...
