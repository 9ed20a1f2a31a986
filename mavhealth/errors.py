"""The project's exceptions.

Each is a :class:`MavhealthError` and also the builtin that fits, so callers that only know
``ValueError`` or ``ArithmeticError`` still catch them.
"""

from __future__ import annotations


class MavhealthError(Exception):
    """Base of every error mavhealth raises on purpose."""


class ConfigError(MavhealthError, ValueError):
    """A configuration value (vehicle profile, filter settings, CLI option) is missing or out of range."""

    def __init__(self, field: str, expected: str, got: object, source: str | None = None):
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: expected {expected}, got {got!r}")
        self.field = field
        self.expected = expected
        self.got = got
        self.source = source


class FilterDivergence(MavhealthError, ArithmeticError):
    """A covariance lost positive definiteness (its Cholesky factorisation failed) or went non-finite.

    Raised instead of silently adding jitter, so that the caller can mark the estimate degraded,
    report it, and restart the filter.
    """

    def __init__(self, what: str, step: int | None = None):
        at = f" at step {step}" if step is not None else ""
        super().__init__(f"filter diverged{at}: {what}")
        self.what = what
        self.step = step


class UsageError(MavhealthError, ValueError):
    """mavhealth was asked for something it cannot do: a command-line argument it cannot use, a call
    out of order (a baseline measured by a monitor that already has one)."""


class MismatchError(MavhealthError, ValueError):
    """Two inputs that are each fine do not fit together: a baseline of another vehicle, motor count or
    steady window; a vehicle profile with another motor count than the vehicle reports."""


class BadMessage(MavhealthError, ValueError):
    """One message of the input whose fields are unusable (NaN or infinite values, a time that cannot
    be): skipped and counted, never taken for what the vehicle did."""


class InputError(MavhealthError, OSError):
    """An input we cannot use at all: a missing or unreadable log, a link that will not open, a log with
    no usable message, a vehicle we cannot model. One clear line, a non-zero exit."""


class OutputError(MavhealthError, OSError):
    """An output (MCAP log, summary JSON) could not be created or written; the message names the path.

    ``path`` is the output that failed and ``reason`` what went wrong; the underlying ``OSError`` (if
    any) is chained as ``__cause__``. ``filename`` is deliberately not set, so that ``str()`` stays
    the message below rather than OSError's ``[Errno …]`` form.
    """

    def __init__(self, path: object, reason: str):
        super().__init__(f"cannot write {path}: {reason}")
        self.path = str(path)
        self.reason = reason


class Interrupted(KeyboardInterrupt):
    """A run ended by a signal after it finished its outputs; ``signal_name`` is ``SIGTERM`` / ``SIGINT``.
    (Raised by :func:`mavhealth.runner.run`; defined here because the runner is compiled with mypyc,
    which cannot compile a subclass of ``KeyboardInterrupt``.)"""

    def __init__(self, signal_name: str):
        super().__init__(signal_name)
        self.signal_name = signal_name
