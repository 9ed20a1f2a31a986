"""mavhealth as a MAVProxy module.

    mavproxy.py --master=udpin:0.0.0.0:14550 --out=udpout:127.0.0.1:14551 \\
                --cmd="module load mavhealth.mavproxy"

(or ``module load mavhealth.mavproxy`` in the MAVProxy console; MAVProxy must run on the Python that
has mavhealth installed). A thin shell over :class:`~mavhealth.pipeline.HealthMonitor`, like the live
and replay loops: every packet MAVProxy receives from the vehicle is decoded and fed to the monitor
through a :class:`~mavhealth.runner.Session`. Health goes

- to every MAVProxy output (``--out``: QGroundControl, Mission Planner) as NAMED_VALUE_FLOAT
  ``LOE1``…``LOEn`` at 5 Hz and STATUSTEXT alerts, sent as the vehicle's system id, component 191;
- to the MAVProxy console (each alert, and the ``mavhealth`` command's table);
- into ``mavhealth.mcap`` and ``mavhealth.summary.json`` in MAVProxy's log directory, finished when the
  module is unloaded or MAVProxy exits.

Commands: ``mavhealth`` (or ``mavhealth status``) prints the per-motor LOE and level;
``mavhealth baseline LOG`` takes a healthy flight of this vehicle (its log, or the file ``mavhealth
baseline`` wrote) and judges the next flights against it (see the README's steady basis). The module
asks the vehicle for the streams it needs, as ``mavhealth listen`` does; MAVProxy's own ``streamrate``
requests may slow them again (``set streamrate -1`` leaves the rates to mavhealth).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from MAVProxy.modules.lib import mp_module

from .cli import LIVE_PARAM_WAIT_S
from .errors import MavhealthError
from .events import Alert, Estimate, InputStats
from .ingest.sources import (
    PARAMS_WANTED,
    STREAM_RATES_HZ,
    decode_stream,
    mavlink,
    request_params,
    request_streams,
)
from .pipeline import HealthMonitor, MonitorConfig
from .runner import Session, read_baseline
from .sinks import run_sinks

log = logging.getLogger(__name__)
OWN_COMPID = 191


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
        self._asked_s: float | None = None
        self._start()
        self.add_command("mavhealth", self.cmd_mavhealth, "per-motor health",
                         ["status", "baseline (FILENAME)"])

    # -- the session -----------------------------------------------------------------------------------
    def _paths(self) -> tuple[Path, Path]:
        folder = self._logdir or Path(getattr(self, "logdir", None) or ".")
        stem = f"mavhealth-{time.strftime('%Y%m%d-%H%M%S')}"
        return folder / f"{stem}.mcap", folder / f"{stem}.summary.json"

    def _start(self) -> None:
        self.monitor = HealthMonitor(None, MonitorConfig(baseline=self._baseline, own_compid=OWN_COMPID,
                                                         param_wait_s=LIVE_PARAM_WAIT_S))
        self.stats = InputStats()
        mcap_path, summary_path = self._paths()
        self.mcap_path, self.summary_path = mcap_path, summary_path

        make_sinks = run_sinks(mcap_path, summary_path, "mavproxy", [_OutputLink(self.mpstate)])
        self.session = Session(self.monitor, make_sinks, "mavproxy", on_event=self._on_event)

    def _stop(self) -> dict | None:
        if self.session is None:
            return None
        summary = self.session.close(self.stats)
        self.session = None
        return summary

    # -- MAVProxy hooks ---------------------------------------------------------------------------------
    def mavlink_packet(self, m) -> None:
        if self.session is None:
            return
        for rec, msg in decode_stream((m,), self.stats):  # counts the bad ones, skips unused types
            try:
                self.session.push(rec, msg)
            except MavhealthError as exc:  # a vehicle we cannot model: say so once and stop listening
                self._say(f"mavhealth: {exc}")
                self._stop()
                return
            self._ask_for_streams()

    def unload(self) -> None:
        summary = self._stop()
        if summary is not None and summary.get("estimates"):
            self._say(f"mavhealth: wrote {self.mcap_path} and {self.summary_path}")
        super().unload()

    # -- commands ----------------------------------------------------------------------------------------
    def cmd_mavhealth(self, args) -> None:
        if not args or args[0] == "status":
            self._say(self.status_text())
        elif args[0] == "baseline" and len(args) == 2:
            self.set_baseline(args[1])
        else:
            self._say("usage: mavhealth [status | baseline LOG]")

    def set_baseline(self, path: str) -> None:
        """Measure the healthy flight in ``path``; the current session is closed and a new one judges
        against it (a baseline changes what the LOE means, so one file does not mix the two)."""
        try:
            base = read_baseline(path, lambda: HealthMonitor(None, MonitorConfig(health_basis="steady")))
        except MavhealthError as exc:
            self._say(f"mavhealth: baseline not taken: {exc}")
            return
        self._baseline = base
        self._stop()
        self._start()
        self._say(f"mavhealth: baseline {path}: steady LOE " + " ".join(f"{v:+.3f}" for v in base.loe))

    def status_text(self) -> str:
        mon = self.monitor
        if mon.profile is None or mon.t_s is None:
            why = mon.why_no_estimate() or "waiting for the vehicle to fly"
            return f"mavhealth: no estimate yet ({why})"
        # t_s is set: the monitor has taken a step, so its levels and reported LOE exist
        levels, loe = mon.levels(), mon._loe
        cells = "  ".join(f"M{i + 1} {v:.2f} {lv}" for i, (v, lv) in enumerate(zip(loe, levels, strict=True)))
        return f"mavhealth t={mon.t_s:.1f}s {mon.gate_state} ({mon.basis}): {cells}"

    # -- helpers -----------------------------------------------------------------------------------------
    def _on_event(self, ev, mon: HealthMonitor) -> None:
        if isinstance(ev, Alert):
            self._say(ev.text)
        elif isinstance(ev, Estimate) and ev.degraded:
            log.warning("t=%.2f s: the filter was restarted", ev.t_s)

    def _ask_for_streams(self) -> None:
        mon = self.monitor
        if mon.sysid is None or mon.compid is None:
            return
        now = time.monotonic()
        if self._asked_s is None or (now - self._asked_s > 5.0 and mon.t_s is None):
            self._asked_s = now
            master = self.mpstate.master() if callable(getattr(self.mpstate, "master", None)) else None
            if master is not None:
                request_streams(master, mon.sysid, mon.compid, STREAM_RATES_HZ)
                request_params(master, mon.sysid, mon.compid, PARAMS_WANTED)

    def _say(self, text: str) -> None:
        console = getattr(self.mpstate, "console", None)
        if console is not None and hasattr(console, "writeln"):
            console.writeln(text)
        else:
            print(text)


def init(mpstate):
    """MAVProxy's entry point (``module load mavhealth.mavproxy``)."""
    return HealthModule(mpstate)
