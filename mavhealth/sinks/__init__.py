"""Sinks: where the pipeline's estimates, alerts and input messages go (see :class:`mavhealth.events.Sink`):
the MCAP log (:mod:`~mavhealth.sinks.mcap`), the summary JSON (:mod:`~mavhealth.sinks.summary`) and
the ground station (:mod:`~mavhealth.sinks.gcs`); :func:`run_sinks` makes a run's set of them.

``mavhealth.sinks.gcs`` (MAVLink out) is not re-exported here: it imports pymavlink, and importing this
package must stay free of that side effect.
"""

from contextlib import ExitStack

from mavhealth.sinks.mcap import McapLimits, McapSink
from mavhealth.sinks.summary import SummaryBuilder, SummarySink, write_summary

__all__ = ["FailedOutput", "McapLimits", "McapSink", "SummaryBuilder", "SummarySink", "run_sinks",
           "write_summary"]


class FailedOutput:
    """Stands in the sink list for an output that could not be opened (``error``, naming its path):
    :class:`mavhealth.runner.Session` reports it once, notes it in the summary and drops it, and the
    run goes on with the other outputs. ``kind`` is ``"mcap"``, ``"summary"`` or ``"gcs"``."""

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


def run_sinks(mcap_path, summary_path, source_name: str, gcs_links=(), rate_hz: float = 5.0,
              record: str = "none"):
    """The ``make_sinks(monitor)`` of a run (:class:`mavhealth.runner.Session`): the MCAP log (its
    inputs recorded as ``record`` says: :data:`mavhealth.sinks.mcap.RECORD_MODES`), the
    summary JSON (written from the summary the session builds and hands to its close) and, if there
    are links to a ground station, the GCS sink, sent as the vehicle. An MCAP that cannot be created is
    a :class:`FailedOutput`: the summary is still written.

    Opening is all or nothing: if a later sink fails to open (``make`` raises), the sinks opened before
    it are closed on the way out — the MCAP is finished, indexed and readable, with the exception's name
    as ``aborted_by`` in its ``mavhealth.counts`` metadata — and the exception propagates as it is. The
    summary sink holds nothing open before its close (which would write a summary of nothing), so
    it has nothing to undo."""

    def make(monitor) -> list:
        n = monitor.profile.n_motors
        with ExitStack() as opened:  # unwound only if a sink fails to open: see pop_all() below
            try:
                mcap = opened.enter_context(McapSink(mcap_path, n, source=source_name,
                                                     vehicle=monitor.profile.name,
                                                     filter_name=monitor.filter_name, record=record))
            except OSError as exc:
                mcap = FailedOutput("mcap", mcap_path, exc)
            summary = SummarySink(summary_path, source_name, monitor.profile.name, monitor.filter_name, n,
                                  own_builder=False)  # the session builds the summary it hands over
            sinks = [mcap, summary]
            if gcs_links:
                from mavhealth.sinks.gcs import GcsSink  # imports pymavlink: only when there is a GCS

                gcs = opened.enter_context(GcsSink(list(gcs_links), n, rate_hz=rate_hz))
                gcs.set_source_system(monitor.sysid)
                sinks.append(gcs)
            opened.pop_all()  # every sink opened: from here on the session closes them
        return sinks

    return make
