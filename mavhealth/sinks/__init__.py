"""Sinks: where the pipeline's estimates, alerts and input messages go (see :class:`mavhealth.events.Sink`).

``mavhealth.sinks.gcs`` (MAVLink out) is not re-exported here: it imports pymavlink, and importing this
package must stay free of that side effect.
"""

from mavhealth.sinks.mcap_log import McapLimits, McapSink
from mavhealth.sinks.summary import SummaryBuilder, SummarySink, write_summary

__all__ = ["McapLimits", "McapSink", "SummaryBuilder", "SummarySink", "write_summary"]
