"""mavhealth as a MAVProxy module.

    mavproxy.py --master=udpin:0.0.0.0:14550 --out=udpout:127.0.0.1:14551 \\
                --cmd="module load mavhealth"

(or ``module load mavhealth`` in the MAVProxy console, or ``--load-module mavhealth``; the longer
``mavhealth.mavproxy`` works too. MAVProxy must run on the Python that has mavhealth installed). A thin
shell over :class:`~mavhealth.monitor.HealthMonitor`, like the live and replay loops, shaped as
MAVProxy's own modules are (``MAVProxy/modules/mavproxy_example.py``): every packet MAVProxy receives
from the vehicle (``mavlink_packet``) is decoded and fed to the monitor through a
:class:`~mavhealth.runner.Session`; what is periodic runs in ``idle_task``. Health goes

- to every MAVProxy output (``--out``, and an ``output sysid`` output of the vehicle: QGroundControl,
  Mission Planner) and to the vehicle itself (its log keeps them: ArduPilot's NVF records) as
  NAMED_VALUE_FLOAT ``LOE1``…``LOEn`` (``rate``, 4 Hz) and STATUSTEXT alerts, sent as the vehicle's
  system id, component 191, with a HEARTBEAT of that component once a second (host
  time; ``MAV_TYPE_ONBOARD_CONTROLLER``, ``MAV_AUTOPILOT_INVALID``) from the moment the vehicle is known
  — none once the monitor has stopped (a vehicle it cannot model) or while nothing has come from the
  vehicle for :data:`VEHICLE_SILENT_S` (nothing is monitored then);
- to the MAVProxy console: each alert (a critical one is also spoken, through MAVProxy's ``say``, once
  per alert), the ``mavhealth`` command's answers, and a status field ``LOE 0.02 0.01 0.63 0.00``
  (green, orange or red by the worst motor's level) where the console has status fields (the
  graphical ``console`` module; the text console ignores it);
- into ``mavhealth-<time>.mcap`` and ``.summary.json`` in MAVProxy's log directory, finished when the
  module is unloaded or MAVProxy exits.

Commands (listed by ``help``, completed by MAVProxy): ``mavhealth`` (or ``mavhealth status``) prints the
per-motor LOE and level and the levels in use; ``mavhealth set`` lists the settings, ``mavhealth set
NAME VALUE`` changes one: ``warning`` and ``critical`` (LOE of the levels, 0.2 and 0.5), ``basis``
(``auto``, ``fast`` or ``steady``), ``filter`` and ``rate`` (NAMED_VALUE_FLOAT Hz, 4);
``mavhealth baseline LOG [--accept-outlier]`` takes a healthy flight of this vehicle (its log, or the
file ``mavhealth baseline`` wrote) and judges flights against it (see the README's steady basis).

When a change applies: a running monitor's levels, basis, filter and baseline are fixed for its
session (:class:`~mavhealth.config.MonitorConfig` is frozen and the judge holds its levels), so a change
applies **from the next flight**: at the vehicle's next arming (the HEARTBEAT's armed bit going on), or
at once while the vehicle is disarmed (or not known yet). Applying it closes the session (its MCAP and
summary are finished) and starts a new one, which is handed what the vehicle said about itself (its
last HEARTBEAT, its parameters). The console says which, and ``mavhealth status`` shows what is
waiting for the next flight.

A baseline is checked before anything changes: one of another vehicle (when the vehicle is already
known) or a flight in which a motor stands out is refused on the console and the running session goes
on untouched; one found to be of another vehicle only once the vehicle is known is dropped, and health
goes on without it at once. A bad command or setting is refused in one line and never stops the health
output. The module asks the vehicle for the streams it needs, as ``mavhealth listen`` does; MAVProxy's
own ``streamrate`` requests may slow them again (``set streamrate -1`` leaves the rates to mavhealth).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from pathlib import Path

from MAVProxy.modules.lib import mp_module, mp_settings

from .config import LIVE_PARAM_WAIT_S, MonitorConfig
from .dialect import mavlink
from .errors import ConfigError, MavhealthError
from .events import LEVELS, NOT_JUDGED_MARK, Alert, Estimate, InputStats, Notice
from .filters import DEFAULT_FILTER, FILTERS
from .health import HealthConfig
from .identity import check_baseline, vehicle_identity
from .ids import MAV_AUTOPILOT_INVALID, OWN_COMPID
from .ingest.records import Heartbeat, ParamValue
from .ingest.sources import (
    PARAMS_WANTED,
    STREAM_RATES_HZ,
    StreamRequests,
    decode_stream,
    flush_loss,
    loss_counters,
    request_params,
    request_streams,
)
from .monitor import HealthMonitor
from .runner import Session, read_baseline
from .sinks import run_sinks

log = logging.getLogger(__name__)
MAX_KEPT_PARAMS = 5000  # parameters of the vehicle kept to tell a new session what the vehicle is
HEARTBEAT_PERIOD_S = 1.0  # host time between the module's HEARTBEATs
VEHICLE_SILENT_S = 3.0  # nothing from the vehicle for this long (host time): no HEARTBEAT of ours
STATUS_PERIOD_S = 0.5  # host time between updates of the console's status field
STATUS_FIELD, STATUS_ROW = "LOE", 5
STATUS_COLOURS = {"ok": "green", "warning": "orange", "critical": "red"}
MAX_RATE_HZ = 50.0  # the fastest NAMED_VALUE_FLOAT rate (the filter steps at the ATTITUDE rate, 50 Hz)
BASES = ("auto", "fast", "steady")
# the settings (MAVProxy's MPSettings): name, type, default, label
SETTINGS = (("warning", float, HealthConfig.warning, "LOE of a warning"),
            ("critical", float, HealthConfig.critical, "LOE of a critical alert"),
            ("basis", str, "auto", "health basis (auto, fast, steady)"),
            ("filter", str, DEFAULT_FILTER, "LOE filter"),
            ("rate", float, 4.0, "NAMED_VALUE_FLOAT rate (Hz)"))
USAGE = "usage: mavhealth [status | set [NAME [VALUE]] | baseline LOG [--accept-outlier]]"


class _Outputs:
    """A file-like object that writes to every MAVProxy output open at the time of the write: the
    ``--out`` ones, the ``output sysid`` one of the vehicle (``sysid()``), if there is one, and the
    vehicle's own link (``master()``), as ``mavhealth listen`` sends back over the link it listens on:
    ArduPilot writes each NAMED_VALUE_FLOAT it receives into its DataFlash log (NVF records), so the
    health is kept in the vehicle's own log too."""

    def __init__(self, mpstate, sysid: Callable[[], int | None], master: Callable[[], object] = lambda: None):
        self.mpstate = mpstate
        self._sysid = sysid
        self._master = master

    def write(self, buf: bytes) -> None:
        outs = list(getattr(self.mpstate, "mav_outputs", []))
        by_sysid = getattr(self.mpstate, "sysid_outputs", None) or {}
        sysid = self._sysid()
        if sysid in by_sysid and by_sysid[sysid] not in outs:
            outs.append(by_sysid[sysid])
        master = self._master()
        if callable(getattr(master, "write", None)) and master not in outs:
            outs.append(master)
        failed = None
        for out in outs:  # every output is tried: one that fails does not starve the others
            try:
                out.write(buf)
            except OSError as exc:
                failed = failed or exc
        if failed is not None:
            raise failed


class _ModuleMAVLink(mavlink.MAVLink):
    """The module's encoder: its own sequence, system and component id (MAVProxy's outputs' own ``mav``
    objects forward the vehicle's packets unchanged and are not touched). The
    :class:`~mavhealth.sinks.gcs.GcsSink` sends through it, without a HEARTBEAT of its own
    (``gcs_heartbeat=False``): the module sends it from ``idle_task`` (:meth:`own_heartbeat`), once a
    second of host time, as MAVLink wants, and from the moment the vehicle is known, not only once it
    is modelled."""

    def own_heartbeat(self) -> None:
        self.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                            mavlink.MAV_STATE_ACTIVE)


class _OutputLink:
    """What :class:`~mavhealth.sinks.gcs.GcsSink` sends through (``.mav``); one for the module's life, so
    that its sequence numbers run on across sessions."""

    def __init__(self, mpstate, sysid: Callable[[], int | None], master: Callable[[], object] = lambda: None):
        self.mav = _ModuleMAVLink(_Outputs(mpstate, sysid, master), srcSystem=1, srcComponent=OWN_COMPID)


def _parse(name: str, text) -> float | str:
    """A setting's value from what was typed; ConfigError naming the setting if it is not one."""
    if name in ("basis", "filter"):
        choices = BASES if name == "basis" else tuple(sorted(FILTERS))
        value = str(text).strip().lower()
        if value not in choices:
            raise ConfigError(name, "one of " + ", ".join(choices), str(text))
        return value
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ConfigError(name, "a number", str(text)) from None
    if not math.isfinite(value):
        raise ConfigError(name, "a finite number", str(text))
    return value


def _checked(values: dict) -> tuple[HealthConfig, float]:
    """The levels and the rate of a set of settings, checked (ConfigError naming what is wrong)."""
    health = HealthConfig(warning=values["warning"], critical=values["critical"])
    rate = values["rate"]
    if not 0 < rate <= MAX_RATE_HZ:
        raise ConfigError("rate", f"a rate in Hz > 0 and <= {MAX_RATE_HZ:g}", rate)
    _parse("basis", values["basis"])
    _parse("filter", values["filter"])
    return health, rate


def _value_text(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _describe(values: dict, names) -> str:
    """``warning 0.25, basis fast`` of the settings ``names`` in ``values``."""
    return ", ".join(f"{n} {_value_text(values[n])}" for n in names)


class HealthModule(mp_module.MPModule):
    def __init__(self, mpstate, logdir: str | Path | None = None,
                 clock: Callable[[], float] = time.monotonic):
        """``clock``: host time in seconds (``time.monotonic``; tests pass their own)."""
        super().__init__(mpstate, "mavhealth", "per-motor health (loss of effectiveness)")
        self._logdir = Path(logdir) if logdir is not None else None
        self._clock = clock
        self.mh_settings = mp_settings.MPSettings(
            [mp_settings.MPSetting(name, kind, default, label, tab="mavhealth",
                                   choice=(list(BASES) if name == "basis" else
                                           sorted(FILTERS) if name == "filter" else None))
             for name, kind, default, label in SETTINGS], title="mavhealth")
        self._running: dict = {}  # the settings the current session runs with
        self._baseline = None  # the current session's baseline
        self._baseline_next = None  # the one chosen for the next session (the same object: no change)
        self.session: Session | None = None
        self._link = _OutputLink(mpstate, lambda: self.monitor.sysid, lambda: self.master)
        self._asked = StreamRequests()
        self._sessions = 0
        # what the vehicle said about itself (its last HEARTBEAT, its parameters): handed to a new
        # session, which would otherwise wait for parameters the vehicle sent once, long ago
        self._vehicle_heartbeat: tuple | None = None
        self._vehicle_params: dict[str, tuple] = {}
        self._heard_s: float | None = None  # host time the vehicle was last heard
        self._fresh_heartbeat: Heartbeat | None = None  # the vehicle's, since the last idle_task
        self._next_heartbeat_s: float | None = None
        self._next_status_s = -math.inf
        self._status_shown: tuple | None = None
        self.heartbeat_errors = 0
        self._start(self._wanted(), None)
        self.add_command("mavhealth", self.cmd_mavhealth, "per-motor health (LOE): status, set, baseline",
                         ["status", "set (MAVHEALTHSETTING)", "baseline (FILENAME) --accept-outlier"])
        self.add_completion_function("(MAVHEALTHSETTING)", self.mh_settings.completion)

    # -- the session -----------------------------------------------------------------------------------
    def _paths(self) -> tuple[Path, Path]:
        folder = self._logdir or Path(getattr(self, "logdir", None) or ".")
        self._sessions += 1  # a session restarted within the same second must not overwrite the last
        stem = f"mavhealth-{time.strftime('%Y%m%d-%H%M%S')}" + (f"-{self._sessions}" if self._sessions > 1
                                                                 else "")
        return folder / f"{stem}.mcap", folder / f"{stem}.summary.json"

    def _wanted(self) -> dict:
        """The settings as they are now (what the next session runs with)."""
        return {name: self.mh_settings.get(name) for name, *_ in SETTINGS}

    def _start(self, values: dict, baseline) -> None:
        health, rate = _checked(values)
        self._running, self._baseline = dict(values), baseline
        self.monitor = HealthMonitor(None, MonitorConfig(filter_name=values["filter"], health=health,
                                                         baseline=baseline, health_basis=values["basis"],
                                                         own_compid=OWN_COMPID,
                                                         param_wait_s=LIVE_PARAM_WAIT_S))
        self.stats = InputStats()
        self._flown = False  # an airborne estimate in this session (before it, no LOE means anything)
        self._senders = loss_counters()  # packets lost per sender, across mavlink_packet calls
        mcap_path, summary_path = self._paths()
        self.mcap_path, self.summary_path = mcap_path, summary_path

        make_sinks = run_sinks(mcap_path, summary_path, "mavproxy", [self._link], rate_hz=rate,
                               gcs_heartbeat=False, background_checkpoints=True)
        self.session = Session(self.monitor, make_sinks, "mavproxy", on_event=self._on_event)
        kept = [self._vehicle_heartbeat] if self._vehicle_heartbeat is not None else []
        for rec, raw in kept + list(self._vehicle_params.values()):
            if not self._push(rec, raw):
                break

    def _restart(self, values: dict, baseline) -> None:
        """The current session closed (said, if it wrote anything) and a new one started."""
        summary = self._stop()
        if summary is not None and summary.get("estimates"):
            self._say(f"mavhealth: wrote {self.mcap_path} and {self.summary_path}")
        self._start(values, baseline)

    def pending(self) -> list[str]:
        """What waits for the next flight: the settings that differ from the running session's, and
        ``baseline`` if another baseline was chosen."""
        wanted = self._wanted()
        out = [name for name, *_ in SETTINGS if wanted[name] != self._running.get(name)]
        return out + (["baseline"] if self._baseline_next is not self._baseline else [])

    def _describe_pending(self) -> str:
        """What waits for the next flight, as it will be ("" if nothing)."""
        names = self.pending()
        parts = [_describe(self._wanted(), [n for n in names if n != "baseline"])]
        if "baseline" in names:
            b = self._baseline_next
            parts.append(f"baseline {b.source}" if b is not None else "no baseline")
        return ", ".join(p for p in parts if p)

    def _apply_now_or_next_flight(self, what: str) -> None:
        """A change made: applied now if the vehicle is disarmed (or not known), else at its next arming;
        said on the console either way."""
        if not self.pending():
            self._say(f"mavhealth: {what}: as this flight runs already; nothing waits for the next flight")
        elif not self.monitor.armed:
            self._restart(self._wanted(), self._baseline_next)
            self._say(f"mavhealth: {what}: applies now (the vehicle is not armed)")
        else:
            self._say(f"mavhealth: {what}: applies from the next flight (at the next arming); this flight "
                      f"goes on with {self._describe_running(self.pending())}")

    def _describe_running(self, names: list[str]) -> str:
        """What the running session has of ``names`` (settings, and ``baseline``)."""
        parts = [_describe(self._running, [n for n in names if n != "baseline"])]
        if "baseline" in names:
            parts.append(f"baseline {self._baseline.source}" if self._baseline is not None else "no baseline")
        return ", ".join(p for p in parts if p)

    def _keep(self, rec, raw) -> None:
        """Remember what the vehicle says about itself, for the next session."""
        mon = self.monitor
        if rec.sysid != mon.sysid or rec.compid == OWN_COMPID:
            return
        if isinstance(rec, Heartbeat) and rec.compid == mon.compid:
            self._vehicle_heartbeat = (rec, raw)
        elif isinstance(rec, ParamValue) and (rec.name in self._vehicle_params
                                              or len(self._vehicle_params) < MAX_KEPT_PARAMS):
            self._vehicle_params[rec.name] = (rec, raw)

    def _push(self, rec, raw) -> bool:
        """One record into the session; False if the session had to stop. A baseline the monitor refuses
        once it knows the vehicle is dropped and a new session goes on without it at once (the running
        settings kept): a bad baseline never stops the health output. Any other error (a vehicle that
        cannot be modelled) is said once and stops the session."""
        try:
            self.session.push(rec, raw)
            return True
        except MavhealthError as exc:
            if self._baseline is None:  # a vehicle we cannot model: say so once and stop listening
                self._say(f"mavhealth: {exc}")
                self._stop()
                return False
            self._say(f"mavhealth: baseline {self._baseline.source} dropped: {exc}; health goes on "
                      "without a baseline")
        if self._baseline_next is self._baseline:
            self._baseline_next = None
        self._stop()
        self._start(self._running, None)
        return self.session is not None

    def _stop(self) -> dict | None:
        if self.session is None:
            return None
        flush_loss(self._senders, self.stats)
        summary = self.session.close(self.stats)
        self.session = None
        return summary

    def _arming(self, rec) -> bool:
        """``rec`` is the vehicle's HEARTBEAT saying it armed, while the monitor has it disarmed."""
        mon = self.monitor
        return isinstance(rec, Heartbeat) and rec.armed and rec.autopilot != MAV_AUTOPILOT_INVALID \
            and mon.sysid is not None and (rec.sysid, rec.compid) == (mon.sysid, mon.compid) \
            and not mon.armed

    # -- MAVProxy hooks ---------------------------------------------------------------------------------
    def mavlink_packet(self, m) -> None:
        if self.session is None:
            return
        # counts the bad and the lost, skips unused types
        for rec, raw in decode_stream((m,), self.stats, self._senders):
            if self._arming(rec) and self.pending():  # the next flight begins: what waited applies now
                what = self._describe_pending()
                self._restart(self._wanted(), self._baseline_next)
                self._say(f"mavhealth: armed: this flight runs with {what}")
                if self.session is None:
                    return
            if not self._push(rec, raw):
                return
            mon = self.monitor
            if not mon.last_accepted:
                continue
            self._heard_s = self._clock()
            self._keep(rec, raw)
            if isinstance(rec, Heartbeat):
                self._fresh_heartbeat = rec
            self._asked.measure(mon, rec, self._heard_s)

    def idle_task(self) -> None:
        """MAVProxy calls it several hundred times a second: the HEARTBEAT, the stream requests and the
        console status field, each when due."""
        now = self._clock()
        self._request_streams(now)
        self._heartbeat(now)
        if now >= self._next_status_s:
            self._next_status_s = now + STATUS_PERIOD_S
            self._show_status()

    def unload(self) -> None:
        summary = self._stop()
        if summary is not None and summary.get("estimates"):
            self._say(f"mavhealth: wrote {self.mcap_path} and {self.summary_path}")
        self._set_status("", "black")
        self.remove_command("mavhealth")
        super().unload()

    # -- commands ----------------------------------------------------------------------------------------
    def cmd_mavhealth(self, args) -> None:
        if not args or args[0] == "status":
            self._say(self.status_text())
        elif args[0] == "set" and len(args) <= 3:
            self.cmd_set(args[1:])
        elif args[0] == "baseline" and len(args) in (2, 3) and args[2:] in ([], ["--accept-outlier"]):
            self.set_baseline(args[1], allow_outlier=len(args) == 3)
        else:
            self._say(USAGE)

    def cmd_set(self, args) -> None:
        """``set``: every setting; ``set NAME``: one; ``set NAME VALUE``: change it (see the module doc for
        when it applies). A bad name or value is refused in one line and nothing changes."""
        names = [s[0] for s in SETTINGS]
        if args and args[0] not in names:
            self._say(f"mavhealth: no setting {args[0]!r}: the settings are {', '.join(names)}")
            return
        if len(args) < 2:
            wanted, waiting = self._wanted(), self.pending()
            for name in args or names:
                label = self.mh_settings.get_setting(name).label
                line = f"mavhealth: {name:>8} {_value_text(wanted[name]):<8} {label}"
                if name in waiting:
                    line += f" (from the next flight; this flight: {_describe(self._running, [name])})"
                self._say(line)
            return
        name, text = args
        try:
            value = _parse(name, text)
            _checked({**self._wanted(), name: value})
        except ConfigError as exc:
            self._say(f"mavhealth: {name} not set: {exc}")
            return
        self.mh_settings.set(name, value)
        self._apply_now_or_next_flight(_describe(self._wanted(), [name]))

    def set_baseline(self, path: str, allow_outlier: bool = False) -> None:
        """Measure the healthy flight in ``path`` and check it against the vehicle (if it is known yet);
        only then is it taken, for the next flight (at once if the vehicle is disarmed: a baseline
        changes what the LOE means, so one flight, and one file, does not mix the two). A baseline that
        cannot be read, is of another vehicle or has a motor that stands out (unless ``allow_outlier``)
        is refused on the console and nothing changes."""
        try:
            base = read_baseline(path, lambda: HealthMonitor(None, MonitorConfig(health_basis="steady")),
                                 allow_outlier=allow_outlier)
            notes = []
            if self.session is not None and self.monitor.vehicle_type is not None:
                notes = check_baseline(base, vehicle_identity(self.monitor), self.monitor.cfg.steady_window_s)
        except MavhealthError as exc:
            self._say(f"mavhealth: baseline not taken: {exc}")
            return
        self._baseline_next = base
        for note in notes:
            self._say(f"mavhealth: note: {note}")
        self._apply_now_or_next_flight(f"baseline {path}: steady LOE "
                                       + " ".join(f"{v:+.3f}" for v in base.loe))

    def status_text(self) -> str:
        mon = self.monitor
        levels = f"levels: warning {self._running['warning']:g}, critical {self._running['critical']:g}"
        waiting = self._describe_pending()
        tail = f"; {levels}" + (f"; from the next flight: {waiting}" if waiting else "")
        if self.session is None:
            return "mavhealth: stopped (see above)" + tail
        if mon.profile is None or mon.t_s is None:
            why = mon.why_no_estimate() or "waiting for the vehicle to fly"
            return f"mavhealth: no estimate yet ({why})" + tail
        if not self._flown:  # stepping on the ground: the LOE there is no measurement yet
            return f"mavhealth t={mon.t_s:.1f}s {mon.gate_state}: not flown yet in this session" + tail
        # t_s is set: the monitor has taken a step, so its levels and reported LOE exist
        levels_now, loe = mon.levels(), mon.reported_loe
        cells = "  ".join(f"M{i + 1} {v:.2f} {lv}" if math.isfinite(v) else
                          f"M{i + 1} {NOT_JUDGED_MARK} not judged"
                          for i, (v, lv) in enumerate(zip(loe, levels_now, strict=True)))
        return f"mavhealth t={mon.t_s:.1f}s {mon.gate_state} ({mon.basis}): {cells}" + tail

    def status_field(self) -> tuple[str, str]:
        """The console's status field: its text (``LOE 0.02 0.01 0.63 0.00``, ``—`` for a motor not
        judged) and colour (the worst motor's level); ``LOE --`` in grey before the session's first
        airborne estimate (the LOE of a vehicle that has not flown is no measurement), ``LOE stopped`` in
        red once the monitor has stopped."""
        mon = self.monitor
        if self.session is None:
            return "LOE stopped", "red"
        loe = mon.reported_loe
        if loe is None or not self._flown:
            return "LOE --", "grey"
        text = "LOE " + " ".join(f"{v:.2f}" if math.isfinite(v) else NOT_JUDGED_MARK for v in loe)
        levels = mon.levels()
        worst = max(levels, key=LEVELS.index) if levels else "ok"
        return text, STATUS_COLOURS[worst]

    # -- helpers -----------------------------------------------------------------------------------------
    def _on_event(self, ev, mon: HealthMonitor) -> None:
        if isinstance(ev, Estimate) and ev.gate == "airborne":
            self._flown = True
        if isinstance(ev, Alert) and ev.level == "critical":
            self.say(ev.text)  # MAVProxy's say: on the console, and spoken with the speech module
        elif isinstance(ev, Alert | Notice):
            self._say(ev.text)
        elif isinstance(ev, Estimate) and ev.degraded:
            log.warning("t=%.2f s: the filter was restarted", ev.t_s)

    def _vehicle_heard(self, now: float) -> bool:
        return self._heard_s is not None and now - self._heard_s <= VEHICLE_SILENT_S

    def _request_streams(self, now: float) -> None:
        """The vehicle asked for its streams and parameters when :class:`StreamRequests` says so (host time;
        a HEARTBEAT of the vehicle since the last call tells it of a gap in them)."""
        hb, self._fresh_heartbeat = self._fresh_heartbeat, None
        if self.session is None or not self._vehicle_heard(now):
            return
        mon = self.monitor
        if self._asked.due(mon, hb, now):
            master = self.master
            if master is None:
                return
            try:
                request_streams(master, mon.sysid, mon.compid, STREAM_RATES_HZ)
                request_params(master, mon.sysid, mon.compid, PARAMS_WANTED)
            except OSError as exc:  # asked again when due; MAVProxy would swallow it silently
                log.warning("asking the vehicle for its streams failed: %s", exc)

    def _heartbeat(self, now: float) -> None:
        """The module's HEARTBEAT on every output, once a second while it monitors a vehicle it heard."""
        mon = self.monitor
        if self.session is None or mon.sysid is None or not self._vehicle_heard(now):
            return
        nxt = self._next_heartbeat_s
        if nxt is not None and now < nxt:
            return
        # on the beat while on time; from now after a pause (a silent vehicle, a stopped session)
        on_time = nxt is not None and now - nxt < HEARTBEAT_PERIOD_S
        self._next_heartbeat_s = (nxt if on_time else now) + HEARTBEAT_PERIOD_S
        mav = self._link.mav
        mav.srcSystem, mav.srcComponent = mon.sysid, OWN_COMPID
        try:
            mav.own_heartbeat()
        except OSError as exc:  # a ground station that went away must not stop the monitor
            self.heartbeat_errors += 1
            if self.heartbeat_errors <= 3:
                log.warning("sending HEARTBEAT failed: %s", exc)

    def _show_status(self) -> None:
        text, colour = self.status_field()
        if (text, colour) != self._status_shown:
            self._set_status(text, colour)

    def _set_status(self, text: str, colour: str) -> None:
        set_status = getattr(self.console, "set_status", None)  # a console without status fields: none
        if set_status is not None:
            set_status(STATUS_FIELD, text, row=STATUS_ROW, fg=colour)
        self._status_shown = (text, colour)

    def _say(self, text: str) -> None:
        self.console.writeln(text)


def init(mpstate, **kwargs):
    """MAVProxy's entry point (``module load mavhealth``, through :func:`mavhealth.init`, or ``module load
    mavhealth.mavproxy``); MAVProxy passes no keywords to a module loaded by name."""
    return HealthModule(mpstate)
