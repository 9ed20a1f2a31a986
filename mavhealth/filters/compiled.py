"""Which implementation of the filter step runs: the compiled core or the numpy reference.

Every filter has two implementations of one step: the numpy code in this package (the reference, the
readable statement of the algorithm) and ``mavhealth.filters._core`` (``_core.c``), a C extension that
computes the same thing about ten times faster (numpy spends most of a 12×12 filter step in per-call
overhead). They agree to rounding; ``tests/test_compiled_core.py`` checks it over whole flights.

Choosing, in order:

1. ``core=`` of the filter (``make_filter(..., core="numpy")``, ``TwoStageUKF(..., core=...)``): for one
   instance, e.g. a test comparing the two;
2. the environment variable ``MAVHEALTH_CORE``: ``numpy`` forces the reference everywhere, ``compiled``
   requires the extension (an error if it is not built), ``auto`` (or unset) is the default;
3. ``auto``: the compiled core when the extension imports and supports the filter (the ``paper6`` and
   ``mavlink12`` measurement models, at most ``MAX_MOTORS`` motors), else the numpy reference.

A filter's ``core`` attribute says which one it runs (``"compiled"`` or ``"numpy"``).
"""

from __future__ import annotations

import logging
import os

from ..errors import ConfigError
from ..model import Measurement

log = logging.getLogger(__name__)

ENV = "MAVHEALTH_CORE"
CHOICES = ("auto", "compiled", "numpy")

try:
    from . import _core
except ImportError as exc:  # not built (a source checkout without a build, or no compiler at install)
    _core = None
    log.debug("mavhealth.filters._core is not available (%s); the filters run the numpy reference", exc)

MAX_MOTORS = _core.MAX_MOTORS if _core is not None else 0
KIND_TWO_STAGE, KIND_AUGMENTED = 0, 1


def available() -> bool:
    """True if the extension is built and imports."""
    return _core is not None


def _unsupported(meas: Measurement, n_motors: int) -> str | None:
    """Why the compiled core cannot run this filter, or None if it can."""
    if _core is None:
        return "the extension mavhealth.filters._core is not built"
    if meas.name not in ("paper6", "mavlink12") or meas.dim != {"paper6": 6, "mavlink12": 12}[meas.name] \
            or meas.angles != slice(3, 6):
        return f"no compiled measurement model {meas.name!r}"
    if not 1 <= n_motors <= MAX_MOTORS:
        return f"{n_motors} motors (the compiled core takes 1 to {MAX_MOTORS})"
    return None


def resolve(core: str | None, meas: Measurement, n_motors: int) -> str:
    """``"compiled"`` or ``"numpy"`` for a filter asked for ``core`` (None: ``MAVHEALTH_CORE``, then auto)."""
    source = "core"
    if core is None:
        core, source = os.environ.get(ENV) or "auto", ENV
    if core not in CHOICES:
        raise ConfigError(source, f"one of {CHOICES}", core)
    if core == "numpy":
        return "numpy"
    why = _unsupported(meas, n_motors)
    if why is None:
        return "compiled"
    if core == "compiled":
        raise ConfigError(source, "a filter the compiled core can run", why)
    log.debug("numpy reference filter: %s", why)
    return "numpy"


def make_core(kind: int, model, meas: Measurement, sp, q_diag, q_loe: float, dt_ref_s: float):
    """The C object holding one filter's constants (model, sigma points, noise) and its step."""
    import numpy as np

    jxx, jyy, jzz = (float(v) for v in model.inertia_kg_m2)
    tx, ty, tz = (float(v) for v in model.trim_rad_s2)
    return _core.Core(kind, meas.name, np.ascontiguousarray(model.mixer, dtype=float), float(model.mass_kg),
                      float(model.g_m_s2), jxx, jyy, jzz, tx, ty, tz, float(sp.c), float(sp.wm[0]),
                      float(sp.wm[1]), float(sp.wc[0]), np.ascontiguousarray(q_diag, dtype=float),
                      float(q_loe), float(dt_ref_s))


class Outputs:
    """The buffer the compiled two-stage step writes its by-products into, and views of it by the
    number of outputs used (cached: a step allocates nothing here).

    The views are overwritten by the next step: whoever keeps one across steps copies it.
    """

    def __init__(self, n_motors: int):
        import numpy as np

        self.layout = _core.LAYOUT
        self.buf = np.zeros(self.layout["size"])
        self.n = n_motors
        self._views: dict[int, tuple] = {}
        self._P_prev = self.buf[self.layout["P_loe_prev"]:][:n_motors * n_motors].reshape(n_motors, n_motors)

    def views(self, m: int) -> tuple:
        """(e, nu, Ls, S, Pyy, H, P_loe_prev) of a step that used ``m`` outputs."""
        v = self._views.get(m)
        if v is None:
            b, lay, n = self.buf, self.layout, self.n
            v = (b[lay["e"]:][:m], b[lay["nu"]:][:m], b[lay["Ls"]:][:m * m].reshape(m, m),
                 b[lay["S"]:][:m * m].reshape(m, m), b[lay["Pyy"]:][:m * m].reshape(m, m),
                 b[lay["H"]:][:m * n].reshape(m, n), self._P_prev)
            self._views[m] = v
        return v
