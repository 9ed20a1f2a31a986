"""mavhealth: per-motor health (loss of effectiveness) of multirotors from MAVLink and flight logs."""

__version__ = "0.1.0"

from . import _native

_native.select()  # before any compiled module is imported: which of them may load (mavhealth/_native.py)


def init(mpstate, **kwargs):
    """MAVProxy's entry point for ``module load mavhealth`` (and ``--load-module mavhealth``): MAVProxy
    imports ``MAVProxy.modules.mavproxy_<name>`` or else the package ``<name>`` and calls its ``init``.
    The module itself is :mod:`mavhealth.mavproxy` (``module load mavhealth.mavproxy`` works too); it is
    imported only here, so that importing mavhealth never imports MAVProxy."""
    from .mavproxy import init as module_init

    return module_init(mpstate, **kwargs)
