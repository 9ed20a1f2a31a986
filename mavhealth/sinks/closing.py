"""``with sink:`` for the file sinks: closed on the way out; after an exception, closed as far as it
can be, and a failure to close logged, so that the run's own exception is the one that is seen."""

from __future__ import annotations

import logging
from typing import ClassVar, Literal

from mypy_extensions import mypyc_attr


@mypyc_attr(allow_interpreted_subclasses=True)  # compiled (mavhealth/_native.py); the live sink is not
class ClosedOnExit:
    """Mixin: ``close_after(exc_type)`` closes after an exception (default: ``close()``);
    ``close_failed`` says, in a few words, what a failure to close then leaves undone, on ``exit_log``."""

    close_failed: ClassVar[str] = "could not close"
    exit_log: ClassVar[logging.Logger] = logging.getLogger(__name__)

    def __enter__(self):
        return self

    def close(self) -> None:
        raise NotImplementedError  # each sink's own

    def close_after(self, exc_type) -> None:
        self.close()

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        if exc_type is None:
            self.close()
            return False
        try:
            self.close_after(exc_type)
        except Exception:  # the run's own exception is the one to see; this one is logged
            self.exit_log.exception("%r: %s after %s", self, self.close_failed, exc_type.__name__)
        return False
