"""``with sink:`` for the file sinks: closed on the way out; after an exception, closed as far as it
can be, and a failure to close logged, so that the run's own exception is the one that is seen."""

from __future__ import annotations

import logging


class ClosedOnExit:
    """Mixin: ``close_after(exc_type)`` closes after an exception (default: ``close()``);
    ``close_failed`` says, in a few words, what a failure to close then leaves undone, on ``exit_log``."""

    close_failed = "could not close"
    exit_log = logging.getLogger(__name__)

    def __enter__(self):
        return self

    def close_after(self, exc_type) -> None:
        self.close()

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.close()
            return False
        try:
            self.close_after(exc_type)
        except Exception:  # the run's own exception is the one to see; this one is logged
            self.exit_log.exception("%r: %s after %s", self, self.close_failed, exc_type.__name__)
        return False
