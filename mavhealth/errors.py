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
