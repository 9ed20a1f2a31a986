"""Sinks: where the pipeline's estimates, alerts and input messages go (see :class:`mavhealth.events.Sink`):
the MCAP log (:mod:`~mavhealth.sinks.mcap`), the summary JSON (:mod:`~mavhealth.sinks.summary`), the
ground station (:mod:`~mavhealth.sinks.gcs`) and a live Foxglove view
(:mod:`~mavhealth.sinks.live_foxglove`); :func:`run_sinks` makes a run's set of them.

``mavhealth.sinks.gcs`` (MAVLink out) and ``mavhealth.sinks.live_foxglove`` (the Foxglove SDK) are not
re-exported here: they import pymavlink and the SDK, and importing this package must stay free of that.
"""

from contextlib import ExitStack
from pathlib import Path

from mavhealth.ids import DATAFLASH_MAGIC, ULOG_MAGIC
from mavhealth.sinks.mcap import McapLimits, McapSink
from mavhealth.sinks.summary import SummaryBuilder, SummarySink, write_summary

__all__ = ["FailedOutput", "McapLimits", "McapSink", "SummaryBuilder", "SummarySink", "input_kind_of",
           "run_sinks", "write_summary"]

# how a log file starts, by what it is, in the order mavhealth.ingest.sources.open_log picks its reader
# (the magic bytes from mavhealth.ids: this package does not import the readers, tests/test_layers.py)
_LOG_MAGIC = (("ulog", ULOG_MAGIC), ("dataflash", DATAFLASH_MAGIC))


def input_kind_of(source_name) -> str:
    """What a run's inputs are (the MCAP's ``input_kind``: the prefix of their topics), from its source:
    ``"ulog"`` or ``"dataflash"`` for a file that starts as a PX4 ULog or an ArduPilot DataFlash log
    does, ``"mavlink"`` for anything else (a tlog, a link's connection string, MAVProxy)."""
    try:
        path = Path(source_name)
        if not path.is_file():
            return "mavlink"
        with path.open("rb") as fh:
            head = fh.read(16)
    except (OSError, TypeError, ValueError):
        return "mavlink"
    return next((kind for kind, magic in _LOG_MAGIC if head.startswith(magic)), "mavlink")


class FailedOutput:
    """Stands in the sink list for an output that could not be opened (``error``, naming its path):
    :class:`mavhealth.runner.Session` reports it once, notes it in the summary and drops it, and the
    run goes on with the other outputs. ``kind`` is ``"mcap"``, ``"summary"``, ``"gcs"`` or
    ``"foxglove"``."""

    def __init__(self, kind: str, path, error: OSError):
        self.kind = kind
        self.path = str(path)
        self.error = error

    def __repr__(self) -> str:
        return f"FailedOutput({self.kind!r}, {self.path!r}, {self.error!r})"

    def estimate(self, e) -> None:
        raise self.error

    alert = message = estimate

    def close(self, summary: dict | None = None) -> None:
        pass


def run_sinks(mcap_path, summary_path, source_name: str, gcs_links=(), rate_hz: float = 4.0,
              record: str = "none", foxglove=None, input_kind: str | None = None,
              gcs_heartbeat: bool = True, background_checkpoints: bool = False):
    """The ``make_sinks(monitor)`` of a run (:class:`mavhealth.runner.Session`): the MCAP log (its
    inputs recorded as ``record`` says: :data:`mavhealth.sinks.mcap.RECORD_MODES`, on topics named by
    ``input_kind``, default :func:`input_kind_of` ``source_name``), the summary JSON (written from the
    summary the session builds and hands to its close), if there are links to a ground station, the GCS
    sink, sent as the vehicle (with its HEARTBEAT unless ``gcs_heartbeat`` is False), and, with
    ``foxglove``, the live Foxglove view. An MCAP that cannot be created is a :class:`FailedOutput`: the
    summary is still written.

    ``foxglove``: an address (``"HOST:PORT"``, :func:`~mavhealth.sinks.live_foxglove.parse_address`) or a
    started :class:`~mavhealth.sinks.live_foxglove.FoxgloveServer`. An address is served at once, here —
    a port in use is an :class:`~mavhealth.errors.OutputError` before the run starts — and the channels
    are advertised when the vehicle is known; the run's end stops the server (it is the run's from here).

    Opening is all or nothing: if a later sink fails to open (``make`` raises), the sinks opened before
    it are closed on the way out — the MCAP is finished, indexed and readable, with the exception's name
    as ``aborted_by`` in its ``mavhealth.counts`` metadata — and the exception propagates as it is. The
    summary sink holds nothing open before its close (which would write a summary of nothing), so
    it has nothing to undo. ``background_checkpoints``: the summary's checkpoints are written by a thread
    of its own (a live link: see :class:`~mavhealth.sinks.summary.SummarySink`)."""

    kind = input_kind_of(source_name) if input_kind is None else input_kind
    live = None
    if foxglove is not None:
        from mavhealth.sinks.live_foxglove import FoxgloveServer, parse_address  # the SDK: only if asked

        live = foxglove if isinstance(foxglove, FoxgloveServer) else FoxgloveServer(*parse_address(foxglove))

    def make(monitor) -> list:
        n = monitor.profile.n_motors
        with ExitStack() as opened:  # unwound only if a sink fails to open: see pop_all() below
            try:
                mcap = opened.enter_context(McapSink(mcap_path, n, source=source_name,
                                                     vehicle=monitor.profile.name,
                                                     filter_name=monitor.filter_name, record=record,
                                                     input_kind=kind))
            except OSError as exc:
                mcap = FailedOutput("mcap", mcap_path, exc)
            summary = SummarySink(summary_path, source_name, monitor.profile.name, monitor.filter_name, n,
                                  own_builder=False,  # the session builds the summary it hands over
                                  background=background_checkpoints)
            sinks = [mcap, summary]
            if gcs_links:
                from mavhealth.sinks.gcs import GcsSink  # imports pymavlink: only when there is a GCS

                gcs = opened.enter_context(GcsSink(list(gcs_links), n, rate_hz=rate_hz,
                                                     heartbeat=gcs_heartbeat))
                gcs.set_source_system(monitor.sysid)
                sinks.append(gcs)
            if live is not None:
                try:
                    sinks.append(opened.enter_context(live.sink(n)))
                except OSError as exc:  # the run goes on without its live view, said once
                    live.stop()
                    sinks.append(FailedOutput("foxglove", live.url, exc))
            opened.pop_all()  # every sink opened: from here on the session closes them
        return sinks

    return make
