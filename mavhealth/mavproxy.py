"""mavhealth as a MAVProxy module.

    mavproxy.py --master=udpin:0.0.0.0:14550 --out=udpout:127.0.0.1:14551 \\
                --cmd="module load mavhealth"

(or ``module load mavhealth`` in the MAVProxy console, or ``--load-module mavhealth``; the longer
``mavhealth.mavproxy`` works too. MAVProxy must run on the Python that has mavhealth installed). A thin
shell over :class:`~mavhealth.pipeline.HealthMonitor`, like the live and replay loops: every packet
MAVProxy receives from the vehicle is decoded and fed to the monitor
through a :class:`~mavhealth.runner.Session`. Health goes

- to every MAVProxy output (``--out``: QGroundControl, Mission Planner) as NAMED_VALUE_FLOAT
  ``LOE1``…``LOEn`` at 5 Hz and STATUSTEXT alerts, sent as the vehicle's system id, component 191;
- to the MAVProxy console (each alert, and the ``mavhealth`` command's table);
- into ``mavhealth.mcap`` and ``mavhealth.summary.json`` in MAVProxy's log directory, finished when the
  module is unloaded or MAVProxy exits.

Commands: ``mavhealth`` (or ``mavhealth status``) prints the per-motor LOE and level;
``mavhealth baseline LOG [--accept-outlier]`` takes a healthy flight of this vehicle (its log, or the
file ``mavhealth baseline`` wrote) and judges the next flights against it (see the README's steady
basis). A baseline is checked before anything changes: one of another vehicle (when the vehicle is
already known) or a flight in which a motor stands out is refused on the console and the running
session goes on untouched; one found to be of another vehicle only once the vehicle is known is dropped,
and health goes on without it. A bad command never stops the health output. The module
asks the vehicle for the streams it needs, as ``mavhealth listen`` does; MAVProxy's own ``streamrate``
requests may slow them again (``set streamrate -1`` leaves the rates to mavhealth).
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

from MAVProxy.modules.lib import mp_module

from .dialect import mavlink
from .errors import MavhealthError
from .events import NOT_JUDGED_MARK, Alert, Estimate, InputStats, Notice
from .identity import check_baseline, vehicle_identity
from .ids import OWN_COMPID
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
from .pipeline import LIVE_PARAM_WAIT_S, HealthMonitor, MonitorConfig
from .runner import Session, read_baseline
from .sinks import run_sinks

log = logging.getLogger(__name__)
MAX_KEPT_PARAMS = 5000  # parameters of the vehicle kept to tell a new session what the vehicle is


class _Outputs:
    """A file-like object that writes to every MAVProxy output open at the time of the write."""

    def __init__(self, mpstate):
        self.mpstate = mpstate

    def write(self, buf: bytes) -> None:
        for out in list(getattr(self.mpstate, "mav_outputs", [])):
            out.write(buf)


class _OutputLink:
    """What :class:`~mavhealth.sinks.gcs.GcsSink` sends through: ``.mav`` packs, ``_Outputs`` writes. The
    module encodes its own messages (its own sequence, system and component id) and does not touch
    the ``mav`` objects of MAVProxy's outputs, which forward the vehicle's packets unchanged."""

    def __init__(self, mpstate):
        self.mav = mavlink.MAVLink(_Outputs(mpstate), srcSystem=1, srcComponent=OWN_COMPID)


class HealthModule(mp_module.MPModule):
    def __init__(self, mpstate, logdir: str | Path | None = None):
        super().__init__(mpstate, "mavhealth", "per-motor health (loss of effectiveness)")
        self._logdir = Path(logdir) if logdir is not None else None
        self._baseline = None
        self.session: Session | None = None
        self._asked = StreamRequests()
        self._sessions = 0
        # what the vehicle said about itself (its last HEARTBEAT, its parameters): handed to a new
        # session, which would otherwise wait for parameters the vehicle sent once, long ago
        self._vehicle_heartbeat: tuple | None = None
        self._vehicle_params: dict[str, tuple] = {}
        self._start()
        self.add_command("mavhealth", self.cmd_mavhealth, "per-motor health",
                         ["status", "baseline (FILENAME) --accept-outlier"])

    # -- the session -----------------------------------------------------------------------------------
    def _paths(self) -> tuple[Path, Path]:
        folder = self._logdir or Path(getattr(self, "logdir", None) or ".")
        self._sessions += 1  # a session restarted within the same second must not overwrite the last
        stem = f"mavhealth-{time.strftime('%Y%m%d-%H%M%S')}" + (f"-{self._sessions}" if self._sessions > 1
                                                                 else "")
        return folder / f"{stem}.mcap", folder / f"{stem}.summary.json"

    def _start(self) -> None:
        self.monitor = HealthMonitor(None, MonitorConfig(baseline=self._baseline, own_compid=OWN_COMPID,
                                                         param_wait_s=LIVE_PARAM_WAIT_S))
        self.stats = InputStats()
        self._senders = loss_counters()  # packets lost per sender, across mavlink_packet calls
        mcap_path, summary_path = self._paths()
        self.mcap_path, self.summary_path = mcap_path, summary_path

        make_sinks = run_sinks(mcap_path, summary_path, "mavproxy", [_OutputLink(self.mpstate)])
        self.session = Session(self.monitor, make_sinks, "mavproxy", on_event=self._on_event)
        kept = [self._vehicle_heartbeat] if self._vehicle_heartbeat is not None else []
        for rec, raw in kept + list(self._vehicle_params.values()):
            if not self._push(rec, raw):
                break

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
        once it knows the vehicle is dropped and a new session goes on without it: a bad baseline never
        stops the health output. Any other error (a vehicle that cannot be modelled) is said once and
        stops the session."""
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
        self._baseline = None
        self._stop()
        self._start()
        return self.session is not None

    def _stop(self) -> dict | None:
        if self.session is None:
            return None
        flush_loss(self._senders, self.stats)
        summary = self.session.close(self.stats)
        self.session = None
        return summary

    # -- MAVProxy hooks ---------------------------------------------------------------------------------
    def mavlink_packet(self, m) -> None:
        if self.session is None:
            return
        # counts the bad and the lost, skips unused types
        for rec, raw in decode_stream((m,), self.stats, self._senders):
            if not self._push(rec, raw):
                return
            self._keep(rec, raw)
            self._ask_for_streams(rec)

    def unload(self) -> None:
        summary = self._stop()
        if summary is not None and summary.get("estimates"):
            self._say(f"mavhealth: wrote {self.mcap_path} and {self.summary_path}")
        super().unload()

    # -- commands ----------------------------------------------------------------------------------------
    def cmd_mavhealth(self, args) -> None:
        if not args or args[0] == "status":
            self._say(self.status_text())
        elif args[0] == "baseline" and len(args) in (2, 3) and args[2:] in ([], ["--accept-outlier"]):
            self.set_baseline(args[1], allow_outlier=len(args) == 3)
        else:
            self._say("usage: mavhealth [status | baseline LOG [--accept-outlier]]")

    def set_baseline(self, path: str, allow_outlier: bool = False) -> None:
        """Measure the healthy flight in ``path`` and check it against the vehicle (if it is known yet);
        only then is the current session closed and a new one started that judges against it (a
        baseline changes what the LOE means, so one file does not mix the two). A baseline that cannot
        be read, is of another vehicle or has a motor that stands out (unless ``allow_outlier``) is
        refused on the console and the current session goes on as it was."""
        try:
            base = read_baseline(path, lambda: HealthMonitor(None, MonitorConfig(health_basis="steady")),
                                 allow_outlier=allow_outlier)
            notes = []
            if self.session is not None and self.monitor.vehicle_type is not None:
                notes = check_baseline(base, vehicle_identity(self.monitor), self.monitor.cfg.steady_window_s)
        except MavhealthError as exc:
            self._say(f"mavhealth: baseline not taken: {exc}")
            return
        self._baseline = base
        self._stop()
        self._start()
        self._say(f"mavhealth: baseline {path}: steady LOE " + " ".join(f"{v:+.3f}" for v in base.loe))
        for note in notes:
            self._say(f"mavhealth: note: {note}")

    def status_text(self) -> str:
        mon = self.monitor
        if mon.profile is None or mon.t_s is None:
            why = mon.why_no_estimate() or "waiting for the vehicle to fly"
            return f"mavhealth: no estimate yet ({why})"
        # t_s is set: the monitor has taken a step, so its levels and reported LOE exist
        levels, loe = mon.levels(), mon.reported_loe
        cells = "  ".join(f"M{i + 1} {v:.2f} {lv}" if math.isfinite(v) else
                          f"M{i + 1} {NOT_JUDGED_MARK} not judged"
                          for i, (v, lv) in enumerate(zip(loe, levels, strict=True)))
        return f"mavhealth t={mon.t_s:.1f}s {mon.gate_state} ({mon.basis}): {cells}"

    # -- helpers -----------------------------------------------------------------------------------------
    def _on_event(self, ev, mon: HealthMonitor) -> None:
        if isinstance(ev, Alert | Notice):
            self._say(ev.text)
        elif isinstance(ev, Estimate) and ev.degraded:
            log.warning("t=%.2f s: the filter was restarted", ev.t_s)

    def _ask_for_streams(self, rec) -> None:
        mon = self.monitor
        now = time.monotonic()
        if self._asked.due(mon, rec, now):
            master = self.mpstate.master() if callable(getattr(self.mpstate, "master", None)) else None
            if master is not None:
                request_streams(master, mon.sysid, mon.compid, STREAM_RATES_HZ)
                request_params(master, mon.sysid, mon.compid, PARAMS_WANTED)
        self._asked.measure(mon, rec, now)

    def _say(self, text: str) -> None:
        console = getattr(self.mpstate, "console", None)
        if console is not None and hasattr(console, "writeln"):
            console.writeln(text)
        else:
            print(text)


def init(mpstate, **kwargs):
    """MAVProxy's entry point (``module load mavhealth``, through :func:`mavhealth.init`, or ``module load
    mavhealth.mavproxy``); MAVProxy passes no keywords to a module loaded by name."""
    return HealthModule(mpstate)
