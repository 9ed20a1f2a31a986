"""LOE filters with one interface (see :mod:`mavhealth.filters.base`).

``aukf``          augmented-state UKF, the paper's baseline
``tsukf``         two-stage UKF, eq. (20)–(44)
``atsukf-paper``  adaptive TSUKF, eq. (45)–(52) read literally (for the reproduction)
``atsukf``        adaptive TSUKF made robust (the default)

Each runs its step in the compiled core (``_core.c``) when it is built, else in numpy; ``core=`` of
:func:`make_filter` and the environment variable ``MAVHEALTH_CORE`` choose (:mod:`.compiled`).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from ..model import Measurement, ModelParams
from .atsukf import PaperATSUKF, RobustATSUKF
from .base import FilterConfig, LoeFilter
from .tsukf import TwoStageUKF
from .ukf import AugmentedUKF, UnscentedKF

FILTERS: dict[str, type[LoeFilter]] = {
    "aukf": AugmentedUKF,
    "tsukf": TwoStageUKF,
    "atsukf-paper": PaperATSUKF,
    "atsukf": RobustATSUKF,
}
DEFAULT_FILTER = "atsukf"


def make_filter(name: str, model: ModelParams, meas: Measurement, config: FilterConfig,
                x0: np.ndarray, core: str | None = None) -> LoeFilter:
    """The filter ``name``; ``core`` ("compiled", "numpy", "auto" or None: ``MAVHEALTH_CORE``) picks the
    implementation of its step (:mod:`mavhealth.filters.compiled`)."""
    if name not in FILTERS:
        raise ConfigError("filter", f"one of {sorted(FILTERS)}", name)
    return FILTERS[name](model, meas, config, x0, core=core)


__all__ = ["FILTERS", "DEFAULT_FILTER", "FilterConfig", "LoeFilter", "UnscentedKF", "make_filter"]
