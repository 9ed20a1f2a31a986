"""The run's summary: per motor what the flight says about it (the verdict), its last and worst LOE, when
it first warned, and the alerts.

Flow: the pipeline owns one :class:`SummaryBuilder`, feeds it every estimate and alert (as it feeds
the sinks), and at the end, also after an exception or a signal, calls
``sink.close(builder.result(stats))`` on every sink. :class:`~mavhealth.sinks.McapSink` stores that dict
in the MCAP; :class:`SummarySink` writes it as JSON with :func:`write_summary`.

- :mod:`~mavhealth.sinks.summary.builder`: the summary dict (its keys are documented there), built
  estimate by estimate, and :class:`JudgedTracker` (why a motor is not judged);
- :mod:`~mavhealth.sinks.summary.verdict`: the verdict rules;
- :mod:`~mavhealth.sinks.summary.sink`: the JSON file and the sink that writes it.

The names are re-exported here; the limits (``MAX_SAMPLES`` …) are read where they are defined, in
:mod:`~mavhealth.sinks.summary.builder`.
"""

from mavhealth.sinks.summary.builder import (
    MAX_ALERTS,
    MAX_REASON_CHARS,
    MAX_REASONS,
    MAX_SAMPLES,
    MAX_STEP_S,
    NOT_JUDGED_NO_VALUE,
    NOT_JUDGED_NOT_YET,
    JudgedTracker,
    SummaryBuilder,
    empty_result,
    input_dict,
    not_judged_reasons,
)
from mavhealth.sinks.summary.sink import SummarySink, write_summary
from mavhealth.sinks.summary.verdict import MIN_JUDGED_S, VERDICTS, vehicle_verdict

__all__ = ["MAX_ALERTS", "MAX_REASONS", "MAX_REASON_CHARS", "MAX_SAMPLES", "MAX_STEP_S", "MIN_JUDGED_S",
           "NOT_JUDGED_NOT_YET", "NOT_JUDGED_NO_VALUE", "VERDICTS", "JudgedTracker", "SummaryBuilder",
           "SummarySink", "empty_result", "input_dict", "not_judged_reasons", "vehicle_verdict",
           "write_summary"]
